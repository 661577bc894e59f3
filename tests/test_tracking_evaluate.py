"""The tracking evaluation harness against hand-computed truth, and the real-footage fixture.

The metrics are checked on synthetic sequences where a scripted tracker's every output is known
and the expected scores are worked out by hand below; IoU and centre-inside are checked against
pixel-mask counting (an independent computation). The fixture is checked against the detector's
own boxes in ``../shared`` (skipped where absent) and for its internal consistency (always).
"""

from __future__ import annotations

import csv
import math
import pathlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import SHARED, require_shared
from fishtrack.tracking.evaluate import (
    TruthTrack,
    VideoFrames,
    box_iou,
    centre_inside,
    evaluate_tracker,
    read_truth_csv,
    score_outputs,
)

FIXTURE = pathlib.Path(__file__).parent / "fixtures" / "aquarium_tracks.csv"
AQUARIUM = SHARED / "data" / "footage" / "aquarium"


class ScriptedTracker:
    """Says what it is told to: ``outputs[k]`` is the k-th ``update``'s return value."""

    def __init__(self, outputs):
        self.outputs = list(outputs)
        self.init_calls = []
        self.seen = []

    def init(self, frame, box):
        self.init_calls.append((int(frame[0, 0]), tuple(box)))
        return None  # as OpenCV's trackers

    def update(self, frame):
        self.seen.append(int(frame[0, 0]))
        return self.outputs[len(self.seen) - 1]


def _frames(first, last):
    """Tiny frames whose pixel (0, 0) holds the frame number, to check what the tracker got."""
    for n in range(first, last + 1):
        yield n, np.full((4, 4), n, dtype=np.int32)


def _truth(first, boxes, visible):
    boxes = np.array([b if v else (math.nan,) * 4 for b, v in zip(boxes, visible)], float)
    n = len(visible)
    return TruthTrack(track_id=7, frames=np.arange(first, first + n), visible=np.array(visible),
                      boxes=boxes, sources=np.array(["hand"] * n))


# Frames 10..19; the fish is the box (20, 20)-(30, 30) in every visible frame, hidden 17..19.
BOX = (20.0, 20.0, 30.0, 30.0)
TRUTH = _truth(10, [BOX] * 10, [True] * 7 + [False] * 3)
SCRIPT = [
    (True, (20, 20, 10, 10)),   # 11: exact                         inside, IoU 1
    (True, (20, 20, 10, 10)),   # 12: exact                         inside, IoU 1
    (True, (21, 19, 10, 10)),   # 13: off by one px                  inside, IoU 81/119
    (True, (26, 20, 10, 10)),   # 14: centre x = 31 > 30             outside, IoU 40/160
    (False, (0, 0, 0, 0)),      # 15: says lost while visible       miss, IoU 0
    (True, (24, 20, 10, 10)),   # 16: centre x = 29                  inside, IoU 60/140
    (False, (0, 0, 0, 0)),      # 17: hidden, says lost              lost reported
    (True, (20, 20, 10, 10)),   # 18: hidden, says ok (a stale box)  not reported
    (False, (0, 0, 0, 0)),      # 19: hidden, says lost              lost reported
]


def test_metrics_on_scripted_tracker_match_hand_computed_values():
    tracker = ScriptedTracker(SCRIPT)
    run = evaluate_tracker(tracker, _frames(5, 25), TRUTH, start_frame=10)
    s = run.score
    assert tracker.init_calls == [(10, (20, 20, 10, 10))]
    assert tracker.seen == list(range(11, 20))
    assert (s.start_frame, s.frames, s.visible_frames, s.hidden_frames) == (10, 9, 6, 3)
    assert s.centre_inside_rate == pytest.approx(4 / 6)       # 11, 12, 13, 16
    assert s.lost_reported_rate == pytest.approx(2 / 3)       # 17, 19
    assert s.mean_iou == pytest.approx((1 + 1 + 81 / 119 + 40 / 160 + 0 + 60 / 140) / 6)
    assert s.frames_to_first_loss == 4                        # frame 14
    assert s.fps > 0
    assert run.init_ok is True
    np.testing.assert_array_equal(run.ok, [o for o, _ in SCRIPT])
    assert np.isnan(run.boxes[4]).all()
    np.testing.assert_array_equal(run.boxes[3], [26, 20, 36, 30])


def test_start_frame_later_and_stop_frame_limit_the_scored_frames():
    tracker = ScriptedTracker(SCRIPT[3:])
    run = evaluate_tracker(tracker, _frames(10, 19), TRUTH, start_frame=13, stop_frame=16)
    assert tracker.init_calls == [(13, (20, 20, 10, 10))]
    assert tracker.seen == [14, 15, 16]
    assert run.score.centre_inside_rate == pytest.approx(1 / 3)
    assert math.isnan(run.score.lost_reported_rate)
    assert run.score.as_dict()["lost_reported_rate"] is None
    assert run.score.frames_to_first_loss == 1


def test_a_tracker_that_never_fails_has_no_first_loss_and_full_rates():
    truth = _truth(0, [(10 + k, 5, 30 + k, 25) for k in range(6)], [True] * 4 + [False] * 2)
    script = [(True, (10 + k, 5, 20, 20)) for k in range(1, 4)] + [(False, None)] * 2
    s = evaluate_tracker(ScriptedTracker(script), _frames(0, 5), truth).score
    assert (s.centre_inside_rate, s.lost_reported_rate, s.mean_iou) == (1.0, 1.0, 1.0)
    assert s.frames_to_first_loss is None


def test_default_start_is_the_first_visible_frame_and_hidden_start_is_refused():
    truth = _truth(0, [BOX] * 4, [False, True, True, True])
    tracker = ScriptedTracker([(True, (20, 20, 10, 10))] * 2)
    run = evaluate_tracker(tracker, _frames(0, 3), truth)
    assert tracker.init_calls[0][0] == 1 and run.score.frames == 2
    with pytest.raises(ValueError, match="not visible at start frame 0"):
        evaluate_tracker(ScriptedTracker([]), _frames(0, 3), truth, start_frame=0)


def test_a_frame_source_that_skips_or_ends_early_is_an_error():
    tracker = ScriptedTracker(SCRIPT)
    skipping = (p for p in _frames(10, 19) if p[0] != 14)
    with pytest.raises(ValueError, match="gave frame 15 where 14 was expected"):
        evaluate_tracker(tracker, skipping, TRUTH)
    with pytest.raises(ValueError, match="ended at frame 15, before stop frame 19"):
        evaluate_tracker(ScriptedTracker(SCRIPT), _frames(10, 15), TRUTH)


def test_init_box_is_rounded_to_whole_pixels():
    truth = _truth(0, [(10.4, 20.6, 50.5, 40.2)] * 2, [True, True])
    tracker = ScriptedTracker([(True, (10, 21, 40, 19))])
    evaluate_tracker(tracker, _frames(0, 1), truth)
    # round(10.4) = 10, round(20.6) = 21, round(50.5) = 50 (banker's), round(40.2) = 40
    assert tracker.init_calls == [(0, (10, 21, 40, 19))]


def _mask(box, size=64):
    m = np.zeros((size, size), bool)
    x0, y0, x1, y1 = box
    m[y0:y1, x0:x1] = True
    return m


int_box = st.tuples(st.integers(0, 40), st.integers(0, 40), st.integers(1, 23),
                    st.integers(1, 23)).map(lambda t: (t[0], t[1], t[0] + t[2], t[1] + t[3]))


@settings(max_examples=200, deadline=None)
@given(int_box, int_box)
def test_iou_equals_pixel_mask_counting(a, b):
    ma, mb = _mask(a), _mask(b)
    expected = (ma & mb).sum() / (ma | mb).sum()
    assert box_iou(np.array(a, float), np.array(b, float)) == pytest.approx(expected)


@settings(max_examples=200, deadline=None)
@given(int_box, int_box)
def test_centre_inside_equals_testing_the_centre_against_the_box(pred, truth):
    cx, cy = (pred[0] + pred[2]) / 2, (pred[1] + pred[3]) / 2
    expected = truth[0] <= cx <= truth[2] and truth[1] <= cy <= truth[3]
    assert bool(centre_inside(np.array(pred, float), np.array(truth, float))) == expected


def test_iou_of_nan_box_is_zero():
    assert box_iou(np.full(4, np.nan), np.array(BOX)) == 0.0


def test_score_outputs_rejects_frames_outside_the_truth():
    with pytest.raises(ValueError, match="outside the truth's 10-19"):
        score_outputs(TRUTH, np.array([20]), np.array([True]), np.zeros((1, 4)), start_frame=10)


# ----------------------------------------------------------------------------- CSV reader
HEADER = "track_id,frame,visible,x0,y0,x1,y1,source\n"


def _write(tmp_path, body):
    p = tmp_path / "t.csv"
    p.write_text(HEADER + body)
    return p


def test_reader_on_independently_written_rows(tmp_path):
    p = _write(tmp_path, "3,5,1,1.5,2,10,12.25,detector\n3,6,0,,,,,hand\n"
                         "3,7,1,2,3,11,13,interpolated\n9,0,1,0,0,4,4,hand\n")
    tracks = read_truth_csv(p)
    t = tracks[3]
    np.testing.assert_array_equal(t.frames, [5, 6, 7])
    np.testing.assert_array_equal(t.visible, [True, False, True])
    np.testing.assert_array_equal(t.boxes[0], [1.5, 2, 10, 12.25])
    assert np.isnan(t.boxes[1]).all()
    assert list(t.sources) == ["detector", "hand", "interpolated"]
    assert list(tracks) == [3, 9]


@pytest.mark.parametrize("body, message", [
    ("1,0,1,0,0,4,4,camera\n", r"line 2: source 'camera' not one of"),
    ("1,0,1,0,0,,4,hand\n", r"line 2: could not convert"),
    ("1,0,1,5,0,4,4,hand\n", r"line 2: empty box"),
    ("1,0,0,0,0,4,4,hand\n", r"line 2: a row with visible 0 has a box"),
    ("1,0,2,0,0,4,4,hand\n", r"line 2: visible must be 0 or 1, got '2'"),
    ("1,0,1,0,0,4,4,hand\n1,2,1,0,0,4,4,hand\n", r"line 3: track 1 jumps from frame 0 to 2"),
    ("", r"no track rows"),
])
def test_reader_errors_name_file_and_line(tmp_path, body, message):
    p = _write(tmp_path, body)
    with pytest.raises(ValueError, match=message) as exc:
        read_truth_csv(p)
    assert str(p) in str(exc.value)


def test_reader_missing_column(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("track_id,frame,x0,y0,x1,y1,source\n")
    with pytest.raises(ValueError, match=r"missing column\(s\) \['visible'\]"):
        read_truth_csv(p)


# ----------------------------------------------------------------------------- the fixture
def test_fixture_is_consistent_on_its_own():
    tracks = read_truth_csv(FIXTURE)
    assert len(tracks) >= 3
    assert sum(int((~t.visible).sum()) for t in tracks.values()) > 0, "no out-of-view frames"
    for t in tracks.values():
        vis = t.visible
        b = t.boxes[vis]
        assert (b[:, 0] >= 0).all() and (b[:, 1] >= 0).all()
        assert (b[:, 2] <= 640).all() and (b[:, 3] <= 360).all()
        # an interpolated box lies between the track's neighbouring non-interpolated boxes
        for i in np.flatnonzero(t.sources == "interpolated"):
            lo = max(j for j in range(i) if t.sources[j] != "interpolated")
            hi = min(j for j in range(i + 1, len(t.frames)) if t.sources[j] != "interpolated")
            assert vis[lo] and vis[hi], f"track {t.track_id} frame {t.frames[i]}"
            pair = t.boxes[[lo, hi]]
            assert (pair.min(0) - 1e-6 <= t.boxes[i]).all() and (t.boxes[i] <= pair.max(0) + 1e-6).all()


def _detections():
    path = require_shared(AQUARIUM / "detections.csv")
    dets = {}
    with open(path, newline="") as fh:
        for rec in csv.DictReader(fh):
            dets.setdefault(int(rec["frame"]), set()).add(
                tuple(round(float(rec[k]), 1) for k in ("x0", "y0", "x1", "y1")))
    return dets


def test_every_detector_row_of_the_fixture_is_a_detection_box():
    dets = _detections()
    n = 0
    for t in read_truth_csv(FIXTURE).values():
        for i in np.flatnonzero(t.sources == "detector"):
            box = tuple(round(float(v), 1) for v in t.boxes[i])
            assert box in dets.get(int(t.frames[i]), set()), \
                f"track {t.track_id} frame {t.frames[i]}: {box} is not a detection"
            n += 1
    assert n > 1000


def test_no_two_tracks_take_the_same_detection():
    seen = {}
    for t in read_truth_csv(FIXTURE).values():
        for i in np.flatnonzero(t.sources == "detector"):
            key = (int(t.frames[i]), tuple(t.boxes[i]))
            assert key not in seen, f"tracks {seen.get(key)} and {t.track_id} share {key}"
            seen[key] = t.track_id


# ----------------------------------------------------------------------------- the real clip
def test_video_frames_of_the_real_clip_in_each_colour_order():
    video = VideoFrames(require_shared(AQUARIUM / "aquarium_640x360.mp4"))
    pairs = list(video.iter(415, color="bgr"))
    assert [n for n, _ in pairs] == [415, 416, 417]
    bgr = pairs[0][1]
    assert bgr.shape == (360, 640, 3) and bgr.dtype == np.uint8
    rgb = video.frame(415, color="rgb")
    np.testing.assert_array_equal(rgb, bgr[..., ::-1])
    gray = video.frame(415, color="gray")
    assert gray.shape == (360, 640)
    with pytest.raises(ValueError, match="ends at frame 417, before frame 500"):
        list(video.iter(416, 500))


def test_video_frames_bad_input(tmp_path):
    with pytest.raises(FileNotFoundError, match="video not found"):
        VideoFrames(tmp_path / "none.mp4")
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video")
    with pytest.raises(ValueError, match="color must be one of"):
        VideoFrames(bad, color="hsv")
    with pytest.raises(ValueError, match="bad.mp4: OpenCV cannot open this video"):
        list(VideoFrames(bad).iter())


def test_opencv_mil_through_the_harness_follows_a_moving_textured_square():
    """OpenCV's own (x, y, w, h) convention end to end: a real tracker on exact synthetic truth."""
    import cv2

    rng = np.random.default_rng(0)
    background = rng.integers(0, 60, (96, 128, 3), dtype=np.uint8)
    patch = rng.integers(150, 255, (20, 20, 3), dtype=np.uint8)
    n = 12
    boxes = [(10.0 + 3 * k, 30.0 + k, 30.0 + 3 * k, 50.0 + k) for k in range(n)]

    def frames():
        for k, (x0, y0, x1, y1) in enumerate(boxes):
            img = background.copy()
            img[int(y0):int(y1), int(x0):int(x1)] = patch
            yield k, img

    truth = _truth(0, boxes, [True] * n)
    run = evaluate_tracker(cv2.TrackerMIL.create(), frames(), truth)
    assert run.score.centre_inside_rate == 1.0
    assert run.score.mean_iou > 0.3  # MIL lags a few px behind the 3 px/frame square
