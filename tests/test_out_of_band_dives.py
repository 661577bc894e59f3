"""``benchmarks.out_of_band_dives.summary`` (issue 12, round 18) on hand-made dive rows whose
counts are known: which dives are out of the 80-100 % band, what they share against the in-band
ones, and the misses' row classes pooled over the out-of-band dives."""

from __future__ import annotations

import pytest

ob = pytest.importorskip("benchmarks.out_of_band_dives")
Q = ("range_m", "bearing_rad", "depth_m")


def _row(name, scenario, size, cov, *, online=1.0, off=0, confirmed=0, used=100, sweep=5.0, misses=None):
    r = {"name": name, "scenario": scenario, "size": size, "seconds": 10.0, "sweep_s": sweep, "contacts": 2,
         "scored": 300, "valid_share": 0.5, "vetoed": 0, "used_rows": used, "off_rows": off,
         "off_rows_confirmed": confirmed, "off_rows_unchecked": off - confirmed, "tracklets": 2}
    for q in Q:
        r[q] = cov
        r[f"{q}_online"] = online
        r[f"{q}_miss_sources"] = {s: 0 for s in ob.SOURCES} | (misses or {})
        r[f"{q}_miss_to_contact_s"] = 2.0
        r[f"{q}_frame_to_contact_s"] = 1.0
        r[f"{q}_sd_factor_for_80"] = 1.5 if cov < 0.8 else 0.5
    return r


def test_summary_counts_the_out_of_band_dives_and_their_misses():
    rows = [_row("a", "two_fish", "320x240", 0.5, online=0.7, off=30, confirmed=20, sweep=7.0,
                 misses={"near_off_fish": 60, "video_off_fish": 20}),
            _row("b", "two_fish", "160x120", 0.79, off=10, sweep=8.0, misses={"video_on_fish": 20}),
            _row("c", "clear", "160x120", 0.8),   # on the band's edge: in
            _row("d", "clear", "320x240", 1.0, online=0.5)]
    s = ob.summary(rows)["bearing_rad"]
    assert (s["out_of_band"], s["dives"]) == (2, 4)
    assert s["by"]["scenario"] == {"clear": [0, 2], "two_fish": [2, 2]}
    assert s["by"]["size"] == {"160x120": [1, 2], "320x240": [1, 2]}
    assert s["median_out_in"]["sweep_s"] == [7.5, 5.0]
    assert s["off_row_share_median_out_in"] == [pytest.approx(0.2), 0.0]
    assert (s["out_with_off_rows"], s["out_with_confirmed_off_rows"]) == (2, 1)
    assert s["miss_sources_out"]["near_off_fish"] == pytest.approx(0.6)
    assert s["miss_sources_out"]["video_on_fish"] == pytest.approx(0.2)
    assert (s["also_out_online"], s["out_online"]) == (1, 2)
