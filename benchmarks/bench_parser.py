"""SeaNet parser throughput (MB/s) on the real Micron capture, against a per-byte Python loop.

Run: ``python -m benchmarks.bench_parser``. Writes ``benchmarks/results/parser.json``.

The stream is the field capture in ``shared/data/seanet`` (641,888 bytes, 765 mtHeadData
packets). Without ``shared/`` the benchmark says so and uses a synthetic stream of emulator
packets with garbage between them. ``SeaNetParser`` is timed fed the whole stream at once, in
4 KiB chunks and in the capture's own datagrams; the peer is a plain per-byte loop (append a
byte, try to frame at the buffer's start) — how a parser is written without ``bytes.find``.
The target (issue 4) is ≥ 50 MB/s; a 115200-baud line carries 0.0115 MB/s.
"""

from __future__ import annotations

import os
import pathlib
import sys

import numpy as np

from benchmarks._common import machine_info, time_call, write_result
from fishtrack.sonar import codec
from fishtrack.sonar.capture import read_udphub_csv
from fishtrack.sonar.parser import SeaNetParser

CAPTURE = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data" / "seanet" / \
    "udphub_micron_dst_2017-11-02.csv"
TARGET_MB_S = 50.0


def per_byte_parse(data: bytes) -> list[bytes]:
    """The peer: a per-byte state loop with the same rules (drop one byte on failure)."""
    out = []
    buf = bytearray()
    for b in data:
        buf.append(b)
        while buf:
            if buf[0] != 0x40:
                del buf[0]
                continue
            if len(buf) < 13:
                break
            length = buf[5] | (buf[6] << 8)
            if bytes(buf[1:5]) != b"%04X" % length or length < 8:
                del buf[0]
                continue
            size = length + 6
            if len(buf) < size:
                break
            if buf[size - 1] != 0x0A:
                del buf[0]
                continue
            out.append(bytes(buf[:size]))
            del buf[:size]
    return out


def synthetic_stream(n_packets: int = 765, n_bins: int = 794) -> bytes:
    rng = np.random.default_rng(0)
    parts = []
    for k in range(n_packets):
        parts.append(codec.encode_packet(codec.encode_head_data(
            bins=rng.integers(0, 256, n_bins), bearing=(1778 + 32 * k) % 6400)))
        if k % 50 == 0:
            parts.append(rng.integers(0, 256, 30, dtype=np.uint8).tobytes())
    return b"".join(parts)


def _feed(data: bytes, chunks: list[bytes] | None, size: int | None):
    p = SeaNetParser()
    out = []
    if chunks is not None:
        for c in chunks:
            out += p.feed(c)
    elif size is None:
        out = p.feed(data)
    else:
        for k in range(0, len(data), size):
            out += p.feed(data[k:k + size])
    out += p.flush()
    return out


def main() -> int:
    if CAPTURE.exists():
        s = read_udphub_csv(CAPTURE)
        data, chunks, source = s.data, [c for _, c in s.chunks()], str(CAPTURE.name)
    else:
        print(f"shared capture not found at {CAPTURE}: using a synthetic stream instead", file=sys.stderr)
        data = synthetic_stream()
        chunks, source = None, "synthetic"
    mb = len(data) / 1e6
    n_ref = len(per_byte_parse(data))
    results = {}
    cases = [("whole", None, None), ("chunks_4096", None, 4096)]
    if chunks is not None:
        cases.append(("datagrams", chunks, None))
    for name, ch, size in cases:
        n = len(_feed(data, ch, size))
        t = time_call(lambda: _feed(data, ch, size), repeats=7, warmup=1)
        results[name] = {"packets": n, **t, "mb_per_s": mb / t["median_s"], "mb_per_s_best": mb / t["min_s"]}
    t_ref = time_call(lambda: per_byte_parse(data), repeats=3, warmup=0)
    ref = {"packets": n_ref, **t_ref, "mb_per_s": mb / t_ref["median_s"], "mb_per_s_best": mb / t_ref["min_s"]}
    payload = {
        "benchmark": "SeaNet parser throughput",
        "source": source,
        "stream_bytes": len(data),
        "target_mb_per_s": TARGET_MB_S,
        "fishtrack": results,
        "peer_per_byte_loop": ref,
        "speedup_vs_per_byte_loop": {k: v["mb_per_s"] / ref["mb_per_s"] for k, v in results.items()},
        "meets_target": all(v["mb_per_s"] >= TARGET_MB_S for v in results.values()),
        # The machine is shared: the load average at the start says how much to trust medians.
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "machine": machine_info(),
    }
    path = write_result("parser", payload)
    for k, v in results.items():
        print(f"SeaNetParser {k:12s}: {v['mb_per_s']:8.1f} MB/s median, {v['mb_per_s_best']:8.1f} best "
              f"({v['packets']} packets)")
    print(f"per-byte loop          : {ref['mb_per_s']:8.2f} MB/s median, {ref['mb_per_s_best']:8.2f} best "
          f"({ref['packets']} packets)")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
