"""The tracker's pose op alone, on the calls a run made: the compiled match against the host match.

Runs ``SiftTracker(detector="opencv")`` (as ``profile_tracker.py`` builds it) over the first
``--updates`` updates of each run, captures every ``JaxBackend.pose_candidates`` call's inputs
(the padded frame and model, as the recogniser passes them), then replays them in this process,
interleaved A B × ``--repeats``: A = the descriptor match by its compiled program
(``fishtrack.core.knn_product.match_on_host`` off), B = the backend as it is. Reports CPU-ms per
call (``time.process_time``, all threads), how many calls the host answered, and whether every
output field of every call is bit-identical between A and B.

    PYTHONPATH=$PWD python benchmarks/pose_replay.py --runs dive60 track1 [--label NAME]

Writes ``benchmarks/results/tracker_profile.json`` under ``--label`` (other labels kept).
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

RESULT = REPO / "benchmarks" / "results" / "tracker_profile.json"


def capture(run: str, updates: int) -> list[tuple]:
    """(model, frame, centre, size, tol) of each pose call of the first ``updates`` updates."""
    from benchmarks import profile_tracker as pt
    from fishtrack import sift_tracker as st
    from fishtrack.core.config import TrackerConfig
    from fishtrack_jax import backend as jb

    calls: list[tuple] = []
    original = jb.JaxBackend.pose_candidates

    def spy(self, model, frame, centre, size, tol, settings):
        if np.asarray(model.valid).any():  # the precompile's empty calls left out
            calls.append((model, frame, np.asarray(centre), size, tol))
        return original(self, model, frame, centre, size, tol, settings)

    jb.JaxBackend.pose_candidates = spy
    try:
        imgs, box, _info, _shape = pt._frames(run)
        tracker = st.SiftTracker(backend="jax", detector="opencv", tracker_config=TrackerConfig())
        tracker.init(imgs[0], box)
        for img in imgs[1:updates + 1]:
            tracker.update(img)
    finally:
        jb.JaxBackend.pose_candidates = original
    return calls


def replay(calls: list[tuple], repeats: int) -> dict:
    from fishtrack.core import knn_product
    from fishtrack.core.config import RecognitionConfig
    from fishtrack_jax import backend as jb

    cfg = RecognitionConfig()
    host = knn_product.match_on_host

    def run(use_host: bool):
        knn_product.match_on_host = host if use_host else (lambda *a, **k: None)
        try:
            c0 = time.process_time()
            outs = [jb.backend.pose_candidates(m, f, c, s, t, cfg) for m, f, c, s, t in calls]
            return (time.process_time() - c0) / len(calls) * 1e3, outs
        finally:
            knn_product.match_on_host = host

    run(False)
    run(True)
    a, b, loads, same = [], [], [], True
    for _ in range(repeats):
        ca, oa = run(False)
        cb, ob = run(True)
        a.append(round(ca, 2))
        b.append(round(cb, 2))
        loads.append(round(os.getloadavg()[0], 1))
        same = same and all(all(np.array_equal(np.asarray(x), np.asarray(y)) and np.asarray(x).dtype == np.asarray(y).dtype
                                for x, y in zip(p, q)) for p, q in zip(oa, ob))
    answered = sum(host(m.descriptors, m.valid, f.descriptors, f.valid, cfg.ratio) is not None for m, f, *_ in calls)
    return dict(calls=len(calls), host_answered=int(answered), A_cpu_ms_per_call=a, B_cpu_ms_per_call=b,
                A_over_B_median=round(float(np.median(a) / np.median(b)), 2), outputs_identical=bool(same),
                loadavg=loads)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", nargs="*", default=["dive60", "track1"])
    ap.add_argument("--updates", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--label", default="pose_replay")
    ap.add_argument("--note", default="")
    ap.add_argument("--out", type=pathlib.Path, default=RESULT)
    args = ap.parse_args(argv)
    results = {}
    for run in args.runs:
        results[run] = replay(capture(run, args.updates), args.repeats)
        print(run, results[run], flush=True)
    doc = json.loads(args.out.read_text()) if args.out.exists() else {}
    doc.setdefault("labels", {})[args.label] = {
        "note": args.note, "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "protocol": __doc__.split("\n\n")[1].replace("\n", " "), "results": results}
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out} [{args.label}]")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
