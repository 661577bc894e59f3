"""Frames from the fish's return to "reacquired": the lost search's schedule and detector.

The scene of ``tests/test_tracking_robust.py::test_lost_when_the_fish_leaves_and_reacquired``
(a textured 80×40 "fish" on a cluttered texture, 320×240, OpenCV's detector), but the fish
leaves past the right edge (30 px/frame), stays out of view for ``--away`` frames (each
value a run), comes back to x = 200 at 30 px/frame and stays there. Per setting and absence:
the frame the fish is fully back, the first frame the tracker says "reacquired" with its box
centre inside the fish, the delay between them, whole-frame searches run and CPU seconds of
the updates (``time.process_time``; load beside it). Exact truth: the fish's box is known.

    PYTHONPATH=$PWD python benchmarks/reacquire_delay.py --away 5 40 120

Writes ``benchmarks/results/reacquire_delay.json`` under ``--label``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))
RESULT = REPO / "benchmarks" / "results" / "reacquire_delay.json"

#: name -> TrackerConfig keywords on top of the default.
SETTINGS = {
    "default": {},
    "single_call": dict(whole_frame_single_call=True),
    "slower": dict(reacquire_slower_after=90, reacquire_slower_every=12),
    "single_slower": dict(whole_frame_single_call=True, reacquire_slower_after=90, reacquire_slower_every=12),
}


def scene():
    sys.path.insert(0, str(REPO / "tests"))
    from test_tracking_robust import _fish_patch, _texture

    bg = _texture(320, 240, seed=3)
    patch, mask = _fish_patch(80)
    return bg, patch, mask


def frame_at(bg, patch, mask, xx: int, y: int = 100):
    f = bg.copy()
    if xx + 80 <= 320:
        f[y:y + 40, xx:xx + 80][mask] = 0.2 + 0.7 * patch[mask]
    elif xx < 320:
        m = mask[:, :320 - xx]
        f[y:y + 40, xx:320][m] = 0.2 + 0.7 * patch[:, :320 - xx][m]
    return f


def path(away: int) -> list[int]:
    out = [150, 180, 210, 240, 270, 300, 330]  # leaving
    out += [400] * away                          # out of view
    out += [330, 300, 270, 240, 210] + [200] * 60  # back, then staying
    return out


def run(name: str, away: int, parts) -> dict:
    from fishtrack import SiftTracker
    from fishtrack.core.config import TrackerConfig

    bg, patch, mask = parts
    t = SiftTracker("jax", detector="opencv", tracker_config=TrackerConfig(**SETTINGS[name]))
    t.init(frame_at(bg, patch, mask, 120), (120, 100, 80, 40))
    searches = [0]
    whole = t._detector.whole_frame
    t._detector.whole_frame = lambda g: searches.__setitem__(0, searches[0] + 1) or whole(g)
    xs = path(away)
    back = next(k for k in range(len(xs)) if k > 7 and xs[k] + 80 <= 320)  # fully in view again
    found, states = None, []
    c0 = time.process_time()
    for k, xx in enumerate(xs):
        ok, b = t.update(frame_at(bg, patch, mask, xx))
        states.append(t.state)
        if found is None and k >= back and ok and xx <= b[0] + b[2] / 2 <= xx + 80:
            found = k
    cpu = time.process_time() - c0
    return {"away_frames": away, "back_frame": back, "on_fish_again_frame": found,
            "delay_frames": None if found is None else found - back, "whole_frame_searches": searches[0],
            "state_on_fish_again": None if found is None else states[found], "updates": len(xs),
            "cpu_s": round(cpu, 2), "loadavg": round(os.getloadavg()[0], 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--away", nargs="*", type=int, default=[5, 40, 120])
    ap.add_argument("--settings", nargs="*", default=list(SETTINGS), choices=list(SETTINGS))
    ap.add_argument("--label", default="current")
    ap.add_argument("--out", type=pathlib.Path, default=RESULT)
    args = ap.parse_args(argv)
    parts = scene()
    doc = json.loads(args.out.read_text()) if args.out.exists() else {}
    doc["benchmark"] = "reacquire_delay"
    doc["protocol"] = __doc__.split("\n\n")[1].replace("\n", " ")
    entry = doc.setdefault("labels", {}).setdefault(args.label, {})
    entry["date_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    for away in args.away:
        for name in args.settings:
            r = run(name, away, parts)
            entry.setdefault(name, {})[str(away)] = r
            print(name, r, flush=True)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
