"""fishtrack run over many recordings: chunked resumable output, atomic files, bad input.

References: the in-memory engine (``fishtrack.track``, no chunks, no store) for every
number; ``hashlib`` and ``pyarrow`` read independently of the store for the manifest;
files written by hand for the bad inputs. Kills are simulated in-process here (a chunk write
that raises, a stray temporary, a corrupted chunk); tests/test_batch_kill.py kills real
subprocesses with SIGKILL.
"""

import csv
import hashlib
import io
import json
import os
import shutil

import numpy as np
import pytest

import fishtrack
from fishtrack.batch import expand_recordings, process_recording, run_batch
from fishtrack.batch import store as store_mod
from fishtrack.batch.reader import prefetch
from fishtrack.batch.runner import plan_batches
from fishtrack.core.config.batch import BatchConfig
from fishtrack.progress import RunProgress
from fishtrack.tracks import Track

SIZE = (160, 120)
BATCH = 8
CHUNK = BatchConfig(chunk_frames=16)  # 30 frames -> chunks of 16 and 14 frames
KW = {"backend": "jax", "method": "gabor", "batch_size": BATCH, "estimator": "ekf",
      "smooth": True, "use_sonar": True, "show_progress": False}


@pytest.fixture(scope="module")
def dives(tmp_path_factory):
    root = tmp_path_factory.mktemp("dives")
    a = fishtrack.make_dive(root / "a", seconds=1.0, seed=3, size=SIZE)
    b = fishtrack.make_dive(root / "b", seconds=0.5, seed=5, size=SIZE)
    return a, b


@pytest.fixture(scope="module")
def reference_csv(dives, tmp_path_factory):
    """track.csv of the in-memory engine, batch size 8, for dive a."""
    tr = fishtrack.track(dives[0], batch_size=BATCH, show_progress=False)
    path = tmp_path_factory.mktemp("ref") / "track.csv"
    tr.to_csv(path)
    return path.read_text()


@pytest.fixture(scope="module")
def clean_run(dives, tmp_path_factory):
    out = tmp_path_factory.mktemp("clean") / "a"
    res = process_recording(dives[0], out, KW, video=False, batch_config=CHUNK)
    assert res.ok, res.message
    return out


def _summary_without_run_facts(path):
    s = json.loads(path.read_text())
    s.pop("timings_s")
    s.pop("run")
    return s


def test_chunked_run_equals_the_in_memory_engine(clean_run, reference_csv):
    assert (clean_run / "track.csv").read_text() == reference_csv
    # track.parquet holds the same table (read with pyarrow, compared with the CSV's text)
    import pyarrow.parquet as pq

    table = pq.read_table(clean_run / "track.parquet")
    rows = list(csv.reader(ln for ln in io.StringIO(reference_csv) if not ln.startswith("#")))
    assert table.column_names == rows[0]
    got = Track.read_csv(clean_run / "track.csv")
    for name in ("x_px", "range_m", "depth_m_sd"):  # the CSV keeps 6 significant digits
        np.testing.assert_allclose(table.column(name).to_numpy(), got[name], rtol=5e-6)
    np.testing.assert_array_equal(table.column("frame").to_numpy(), np.arange(30))


def test_manifest_lists_chunks_with_checksums_and_frame_ranges(clean_run):
    import pyarrow.parquet as pq

    m = json.loads((clean_run / "manifest.json").read_text())
    assert [(c["first_frame"], c["stop_frame"], c["rows"]) for c in m["chunks"]] == \
        [(0, 16, 16), (16, 30, 14)]
    for c in m["chunks"]:
        data = (clean_run / c["file"]).read_bytes()
        assert hashlib.sha256(data).hexdigest() == c["sha256"]
        frames = pq.read_table(clean_run / c["file"]).column("frame").to_numpy()
        np.testing.assert_array_equal(frames, np.arange(c["first_frame"], c["stop_frame"]))
    assert m["settings"]["batch_size"] == BATCH and m["settings"]["chunk_frames"] == 16
    assert set(m["outputs"]) == {"track.parquet", "track.csv", "track.csv.meta.json",
                                 "track.png", "innovations.png", "summary.json"}


def test_summary_holds_provenance(clean_run, dives):
    s = json.loads((clean_run / "summary.json").read_text())
    assert s["fishtrack_version"] == fishtrack.__version__
    video = dives[0] / "video.mkv"
    assert s["inputs"]["video"]["bytes"] == video.stat().st_size
    assert s["inputs"]["video"]["sha256"] == hashlib.sha256(video.read_bytes()).hexdigest()
    meta = json.loads((dives[0] / "metadata.json").read_text())
    assert s["settings"]["recording"]["camera"] == meta["camera"]
    assert s["settings"]["recording"]["fish"] == meta["fish"]
    fc = s["settings"]["feature_config"]
    assert isinstance(fc, dict) and fc  # the whole Gabor configuration, as a dict
    assert isinstance(s["settings"]["fusion_config"], dict)
    assert {"perception", "estimation", "export", "total"} <= set(s["timings_s"])
    assert "annotated.mp4: --no-video" in s["skipped"]
    assert "annotated.mp4" not in s["outputs"]
    assert "enabled" in s["run"]["compile_cache"]


def test_rerun_recomputes_nothing(clean_run, dives):
    before = {p.name: p.stat().st_mtime_ns for p in clean_run.rglob("*") if p.is_file()}
    res = process_recording(dives[0], clean_run, KW, video=False, batch_config=CHUNK)
    assert res.ok
    after = {p.name: p.stat().st_mtime_ns for p in clean_run.rglob("*") if p.is_file()}
    assert before == after


def test_killed_during_chunks_resumes_to_identical_output(dives, clean_run, tmp_path,
                                                          monkeypatch):
    out = tmp_path / "a"
    real = store_mod.ChunkStore.write_chunk
    calls = {"n": 0}

    def dies_after_first(self, *a, **k):
        if calls["n"] == 1:
            raise RuntimeError("simulated kill before chunk 1 was written")
        calls["n"] += 1
        return real(self, *a, **k)

    monkeypatch.setattr(store_mod.ChunkStore, "write_chunk", dies_after_first)
    res = process_recording(dives[0], out, KW, video=False, batch_config=CHUNK)
    assert not res.ok and "simulated kill" in res.message
    monkeypatch.setattr(store_mod.ChunkStore, "write_chunk", real)
    chunk0 = (out / "stage1" / "chunk-00000.parquet").stat().st_mtime_ns
    # a half-written temporary and an unlisted chunk, as a kill mid-write leaves them
    (out / "stage1" / ".chunk-00001.x1y2z3.partial.parquet").write_bytes(b"PAR1 half")
    (out / "stage1" / "chunk-00007.parquet").write_bytes(b"not listed")
    res = process_recording(dives[0], out, KW, video=False, batch_config=CHUNK)
    assert res.ok, res.message
    assert (out / "stage1" / "chunk-00000.parquet").stat().st_mtime_ns == chunk0  # reused
    assert res.summary["run"]["chunks_reused"] == 1
    assert res.summary["run"]["chunks_computed"] == 1
    assert sorted(p.name for p in (out / "stage1").iterdir()) == \
        ["chunk-00000.parquet", "chunk-00001.parquet"]
    assert any("chunk-00007.parquet: not in the manifest" in d
               for d in res.summary["run"]["discarded"])
    assert (out / "track.csv").read_bytes() == (clean_run / "track.csv").read_bytes()
    assert (out / "track.parquet").read_bytes() == (clean_run / "track.parquet").read_bytes()
    assert _summary_without_run_facts(out / "summary.json") == \
        _summary_without_run_facts(clean_run / "summary.json")


def test_corrupt_chunk_is_discarded_and_redone(dives, clean_run, tmp_path):
    out = shutil.copytree(clean_run, tmp_path / "a")
    chunk1 = out / "stage1" / "chunk-00001.parquet"
    data = bytearray(chunk1.read_bytes())
    data[len(data) // 2] ^= 0xFF
    chunk1.write_bytes(bytes(data))
    (out / "track.csv").write_text("frame,time_s\n0,0\n")  # a damaged output
    res = process_recording(dives[0], out, KW, video=False, batch_config=CHUNK)
    assert res.ok, res.message
    assert any("chunk-00001.parquet: checksum mismatch" in d
               for d in res.summary["run"]["discarded"])
    assert res.summary["run"]["chunks_reused"] == 1
    assert (out / "track.csv").read_bytes() == (clean_run / "track.csv").read_bytes()


def test_other_settings_are_refused_unless_forced(dives, clean_run, tmp_path):
    out = shutil.copytree(clean_run, tmp_path / "a")
    other = {**KW, "estimator": "hold-last"}
    res = process_recording(dives[0], out, other, video=False, batch_config=CHUNK)
    assert not res.ok
    assert "holds a run with other settings" in res.message and "estimator" in res.message
    assert "--force" in res.message
    assert (out / "track.csv").read_bytes() == (clean_run / "track.csv").read_bytes()
    # another dive into the same folder is refused too (its inputs differ)
    res = process_recording(dives[1], out, KW, video=False, batch_config=CHUNK)
    assert not res.ok and "inputs." in res.message
    res = process_recording(dives[0], out, other, video=False, batch_config=CHUNK, force=True)
    assert res.ok, res.message
    assert json.loads((out / "manifest.json").read_text())["settings"]["estimator"] == \
        "hold-last"


def test_a_folder_with_foreign_outputs_is_refused(dives, tmp_path):
    out = tmp_path / "old"
    out.mkdir()
    (out / "track.csv").write_text("frame\n")
    res = process_recording(dives[0], out, KW, video=False, batch_config=CHUNK)
    assert not res.ok and "no manifest.json" in res.message and "--force" in res.message


def test_stale_video_is_removed_and_not_claimed(dives, tmp_path):
    out = tmp_path / "b"
    kw = {**KW, "estimator": "none"}  # the video is what is tested, not the fusion
    res = process_recording(dives[1], out, kw, video=True, batch_config=CHUNK)
    assert res.ok and (out / "annotated.mp4").stat().st_size > 0
    assert "annotated.mp4" in res.summary["outputs"]
    res = process_recording(dives[1], out, kw, video=False, batch_config=CHUNK)
    assert res.ok
    assert not (out / "annotated.mp4").exists()
    assert "annotated.mp4" not in res.summary["outputs"]
    assert res.summary["run"]["chunks_computed"] == 0  # output-only change: stage 1 reused


def test_batch_size_is_capped_at_the_recording_length(dives, tmp_path):
    assert plan_batches(15, 4096, 1920)[:2] == (15, 1920)  # 1920 = 128 batches of 15
    assert plan_batches(300, 16, 1800)[:2] == (16, 1808)
    # an 8-frame dive: the capped batch is the shape the other tests compiled
    eight = fishtrack.make_dive(tmp_path / "eight", seconds=8 / 30, seed=3, size=SIZE,
                                sonar=False)
    res = process_recording(eight, tmp_path / "o", {**KW, "batch_size": 4096,
                                                     "estimator": "none"},
                            video=False, batch_config=BatchConfig())
    assert res.ok, res.message
    assert res.summary["settings"]["batch_size"] == 8
    assert any("batch size capped at the recording's 8 frames (asked 4096)" in s
               for s in res.summary["skipped"])
    assert len(Track.read_csv(tmp_path / "o" / "track.csv")) == 8


def test_all_invalid_track_is_an_error(dives, tmp_path):
    # a dive whose frames are all black: nothing for the Gabor path to find
    from fishtrack.video import VideoWriter

    d = shutil.copytree(dives[1], tmp_path / "black", ignore=shutil.ignore_patterns("video.mkv"))
    with VideoWriter(d / "video.mkv", 30.0, SIZE) as w:
        for _ in range(15):
            w.write(np.zeros((SIZE[1], SIZE[0], 3), np.uint8))
    res = process_recording(d, tmp_path / "o", KW, video=False, batch_config=CHUNK)
    assert not res.ok
    assert "no frame of 15 gave a valid fish position (all-NaN track)" in res.message
    assert (tmp_path / "o" / "track.csv").exists()  # what was computed is kept


def test_bad_recordings_fail_alone(dives, tmp_path):
    bad_meta = shutil.copytree(dives[1], tmp_path / "badmeta")
    meta = json.loads((bad_meta / "metadata.json").read_text())
    meta["fps"] = "abc"
    (bad_meta / "metadata.json").write_text(json.dumps(meta))
    short_truth = shutil.copytree(dives[1], tmp_path / "shorttruth")
    lines = (short_truth / "truth.csv").read_text().splitlines()
    (short_truth / "truth.csv").write_text("\n".join(lines[:5]) + "\n")
    not_rec = tmp_path / "holiday_photos"
    not_rec.mkdir()
    notes = tmp_path / "notes.dat"
    notes.write_bytes(b"\x00\x01 not a recording")
    listing = tmp_path / "season.txt"
    listing.write_text(f"# a season\n{dives[1]}\n{tmp_path / 'missing'}  # gone\n\n"
                       f"{bad_meta}\n{short_truth}\n{not_rec}\n{notes}\n")
    recs = expand_recordings([listing])
    assert [r.name for r in recs] == ["b", "missing", "badmeta", "shorttruth",
                                      "holiday_photos", "notes.dat"]
    results = run_batch(recs, tmp_path / "out", KW, video=False, batch_config=CHUNK)
    by = {r.name: r for r in results}
    assert by["b"].ok and (tmp_path / "out" / "b" / "track.csv").exists()
    assert "missing: no such dive folder or file" in by["missing"].message
    assert "metadata.json" in by["badmeta"].message and "fps" in by["badmeta"].message
    assert "truth.csv has 4 rows but the video has 15 frames" in by["shorttruth"].message
    assert "not a recording (no metadata.json in the folder)" in by["holiday_photos"].message
    assert ("notes.dat is neither a dive folder (a folder with metadata.json) nor a video"
            in by["notes.dat"].message)
    for r in results:
        assert "\n" not in r.message
    # failures before the first frame leave no stage-1 work behind
    assert not (tmp_path / "out" / "shorttruth" / "stage1").exists()


def test_same_basename_gets_unique_names(tmp_path):
    for sub in ("x/dive", "y/dive", "z"):
        (tmp_path / sub).mkdir(parents=True)
    recs = expand_recordings([tmp_path / "x/dive", tmp_path / "y/dive", tmp_path / "z"])
    names = [r.name for r in recs]
    assert len(set(names)) == 3 and names[2] == "z"
    assert all(n.startswith("dive-") and len(n) == len("dive-") + 8 for n in names[:2])
    # the name does not depend on the order given
    again = expand_recordings([tmp_path / "y/dive", tmp_path / "x/dive"])
    assert {r.name for r in again} == set(names[:2])


def test_cli_exit_status_counts_failures_and_json_progress(dives, tmp_path, capsys,
                                                           monkeypatch):
    from fishtrack.cli import main

    monkeypatch.setenv("FISHTRACK_COMPILE_CACHE", "0")  # leave this process's JAX as it is
    rc = main(["run", str(dives[1]), str(tmp_path / "nope"), str(tmp_path / "nope2"),
               "--out", str(tmp_path / "o"), "--batch-size", str(BATCH), "--chunk-frames",
               "8", "--no-video", "--json-progress"])
    cap = capsys.readouterr()
    assert rc == 2
    events = [json.loads(line) for line in cap.out.splitlines()]
    kinds = [e["event"] for e in events]
    assert kinds[0] == "start" and kinds[-1] == "end" and events[-1]["failed"] == 2
    frames = [e for e in events if e["event"] == "frames"]
    assert frames[-1]["frames_done"] == 15 and frames[-1]["frames_total"] == 15
    assert frames[-1]["all_frames_total"] == 15  # the two missing ones count no frames
    done = {e["recording"]: e for e in events if e["event"] == "done"}
    assert done["b"]["ok"] and not done["nope"]["ok"]
    err = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert err[0].startswith("fishtrack run: error: nope: ")
    assert err[-1] == "fishtrack run: 2 of 3 recordings failed: nope, nope2"
    assert (tmp_path / "o" / "b" / "track.csv").exists()


def test_plain_video_runs_with_the_camera_and_fish_prior_from_options(dives, tmp_path,
                                                                       capsys, monkeypatch):
    """A video without metadata.json is a recording (issue 14): no truth, no sonar; the
    camera and fish prior come from the options, are printed and land in summary.json."""
    import math

    from fishtrack.cli import main
    from fishtrack.video import VideoReader

    monkeypatch.setenv("FISHTRACK_COMPILE_CACHE", "0")
    video = shutil.copy(dives[1] / "video.mkv", tmp_path / "my clip.mkv")
    out = tmp_path / "o"
    rc = main(["run", str(video), "--out", str(out), "--batch-size", str(BATCH),
               "--hfov-deg", "70", "--fish-length-m", "0.25", "--no-video", "--quiet"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    s = json.loads((out / "summary.json").read_text())
    width = VideoReader(video).width
    focal = width / 2 / math.tan(math.radians(70) / 2)  # the pinhole's, independently
    assert s["assumed"]["camera"]["focal_px"] == pytest.approx(focal, rel=1e-9)
    assert s["assumed"]["camera"]["source"] == "--hfov-deg"
    assert s["assumed"]["fish"]["length_m"] == 0.25
    assert s["assumed"]["fish"]["source"] == "--fish-length-m"
    assert s["settings"]["recording"]["camera"]["focal_px"] == pytest.approx(focal, rel=1e-9)
    assert s["settings"]["recording"]["fish"]["length_m"] == 0.25
    assert s["frames"] == 15 and s["evaluation"] is None
    assert "sonar: the recording has no sonar capture" in s["skipped"]
    assert "evaluation: the recording has no truth" in s["skipped"]
    assert f"camera: focal length {focal:.1f} px = 70.0 deg" in cap.out
    assert "fish length prior: 0.250 m" in cap.out and "from --fish-length-m" in cap.out
    with open(out / "track.csv", newline="") as fh:
        assert len(list(csv.DictReader(fh))) == 15
    # the same command again: finished, nothing recomputed
    rc = main(["run", str(video), "--out", str(out), "--batch-size", str(BATCH),
               "--hfov-deg", "70", "--fish-length-m", "0.25", "--no-video", "--quiet"])
    assert rc == 0
    assert json.loads((out / "summary.json").read_text())["run"] == s["run"]
    # the default camera is printed as a default, with what to pass
    rc = main(["run", str(video), "--out", str(tmp_path / "o2"), "--batch-size", str(BATCH),
               "--no-video", "--quiet"])
    assert rc == 0
    assert "pass --focal-px or --hfov-deg for your camera" in capsys.readouterr().out


def test_progress_json_fields():
    buf = io.StringIO()
    p = RunProgress("json", 100, stream=buf, interval_s=0.0)
    p("start", name="r", total=100)
    p("frames", name="r", done=0, total=100)
    p("frames", name="r", done=50, total=100)
    p("done", name="r", ok=True, message="")
    p.close(1, 0)
    ev = [json.loads(x) for x in buf.getvalue().splitlines()]
    assert [e["event"] for e in ev] == ["start", "frames", "frames", "done", "end"]
    assert ev[2]["frames_done"] == 50 and ev[2]["fps"] > 0 and ev[2]["eta_s"] >= 0
    assert ev[2]["all_frames_total"] == 100


def test_prefetch_keeps_order_bounds_the_queue_and_forwards_errors():
    import threading
    import time

    made = []

    def items():
        for i in range(50):
            made.append(i)
            yield i

    it = prefetch(items(), depth=2)
    assert next(it) == 0
    time.sleep(0.2)
    assert len(made) <= 4  # one consumed, two queued, one waiting to be put
    assert list(it) == list(range(1, 50))

    def broken():
        yield 1
        raise OSError("frame 2: decode failed")

    got = []
    with pytest.raises(OSError, match="frame 2: decode failed"):
        for x in prefetch(broken()):
            got.append(x)
    assert got == [1]
    n_threads = threading.active_count()
    gen = prefetch(iter(range(1000)), depth=1)
    next(gen)
    gen.close()  # stopping early ends the producer thread
    time.sleep(0.3)
    assert threading.active_count() <= n_threads


def test_bad_cpu_device_count_is_refused(dives, tmp_path, capsys):
    from fishtrack.cli import main

    rc = main(["run", str(dives[1]), "--out", str(tmp_path / "o"), "--cpu-devices", "0"])
    assert rc != 0
    assert "--cpu-devices must be >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_parts_of_chunk_tasks_are_adopted_and_foreign_ones_dropped(dives, clean_run, tmp_path):
    """One task per chunk (Dask) leaves parts in stage1-parts/; the recording's task adopts
    the whole parts of its own run and removes the rest (other settings, damaged bytes, a
    part without its sidecar); the files equal a plain run's."""
    from fishtrack.batch.runner import compute_chunk, prepare_recording
    from fishtrack.batch.store import PARTS_DIR, fingerprint, write_part

    out = tmp_path / "a"
    prep = prepare_recording(dives[0], out, KW, CHUNK)
    assert prep.n_chunks == 2
    assert compute_chunk(prep.dive_folder, out, KW, prep.settings, 0, CHUNK) == 16
    parts = out / PARTS_DIR
    (good,) = parts.glob("chunk-00000-*.parquet")
    # chunk 1 from a run with other settings, and a damaged copy claiming this run
    cols = {"frame": np.arange(16, 30), "valid": np.zeros(14, bool)}
    write_part(out, "0" * 64, 1, 16, 30, cols, [])
    fp = fingerprint(prep.settings)
    bad = write_part(out, fp, 1, 16, 30, cols, [])
    bad.write_bytes(bad.read_bytes()[:-5] + b"xxxxx")
    (parts / "chunk-00001-orphan.parquet").write_bytes(b"no sidecar")
    res = process_recording(dives[0], out, KW, video=False, batch_config=CHUNK)
    assert res.ok, res.message
    run = res.summary["run"]
    assert run["chunks_by_tasks"] == 1 and run["chunks_computed"] == 1, run
    assert not parts.exists()
    assert (out / "track.csv").read_bytes() == (clean_run / "track.csv").read_bytes()
    assert (out / "track.parquet").read_bytes() == (clean_run / "track.parquet").read_bytes()
    assert not good.exists()


def test_sonar_in_background_gives_the_same_files(dives, clean_run, tmp_path):
    """BatchConfig(sonar_in_background=True) runs the sonar stage in a thread during stage 1
    (off by default: it saved nothing measurable here); the files are those of the plain run
    byte for byte (summary.json less how the run went)."""
    out = tmp_path / "bg"
    res = process_recording(dives[0], out, KW, video=False,
                            batch_config=BatchConfig(chunk_frames=16, sonar_in_background=True))
    assert res.ok, res.message
    # the sonar stage did run (in its thread; this 1 s dive's capture holds no full sweep)
    assert "sonar_capture" in res.summary["inputs"]
    assert res.summary["timings_s"]["sonar_in_estimation"] > 0
    for name in ("track.csv", "track.parquet", "track.csv.meta.json"):
        assert (out / name).read_bytes() == (clean_run / name).read_bytes(), name
    a, b = (_summary_without_run_facts(d / "summary.json") for d in (out, clean_run))
    a.pop("source"), b.pop("source")
    assert a == b


def test_stage2_warm_up_gives_the_same_files(dives, clean_run, tmp_path):
    """BatchConfig(warm_up_stage2=True) imports stage 2's modules in a thread during stage 1
    (fishtrack.batch.warmup; off by default: it did not pay on 2 cores): every file the same
    bytes as the plain run's, the plots included."""
    out = tmp_path / "warm"
    res = process_recording(dives[0], out, KW, video=False,
                            batch_config=BatchConfig(chunk_frames=16, warm_up_stage2=True))
    assert res.ok, res.message
    for name in ("track.csv", "track.parquet", "track.csv.meta.json", "track.png",
                 "innovations.png"):
        assert (out / name).read_bytes() == (clean_run / name).read_bytes(), name
    a, b = (_summary_without_run_facts(d / "summary.json") for d in (out, clean_run))
    a.pop("source"), b.pop("source")
    assert a == b
