"""``fishtrack label`` and ``fishtrack tune-gabor`` end to end on a tiny synthetic dive.

References: the frames as OpenCV decodes the video (for the label PNGs); the dive's truth
masks, turned into a CSV here as a user would type it; the hard feature path's detection on
the held-out frames, measured by this test (not the command's printout), for the decision
to keep or replace the preset.
"""

import json

import cv2
import numpy as np
import pytest

from fishtrack.cli import main
from fishtrack.core.config.features import FeatureConfig
from fishtrack.labels import read_coco
from fishtrack.tune_gabor import load_feature_config


@pytest.fixture(scope="module")
def dive(tmp_path_factory):
    from fishtrack.synth import make_dive

    return make_dive(tmp_path_factory.mktemp("tune") / "clear", "clear", seconds=1.0, seed=0,
                     size=(128, 96), sonar=False)


def _video(dive):
    return next(p for p in dive.iterdir() if p.name.startswith("video."))


def test_label_writes_the_frames_and_a_coco_template(dive, tmp_path):
    out = tmp_path / "labels.json"
    assert main(["label", str(_video(dive)), "--frames", "0,5,9", "--out", str(out)]) == 0
    lab = read_coco(out.read_bytes(), str(out))
    assert lab.indices == [0, 5, 9] and lab.negatives == [0, 5, 9]  # nothing drawn yet
    doc = json.loads(out.read_text())
    cap = cv2.VideoCapture(str(_video(dive)))
    decoded = []
    for _ in range(10):
        ok, bgr = cap.read()
        assert ok
        decoded.append(bgr)
    for img in doc["images"]:
        png = cv2.imread(str(out.parent / img["file_name"]))
        assert png.shape == (96, 128, 3) == (img["height"], img["width"], 3)
        np.testing.assert_array_equal(png, decoded[img["frame_index"]])


def test_label_bad_frames_fail_with_a_message(dive, tmp_path, capsys):
    assert main(["label", str(_video(dive)), "--frames", "0,x", "--out", str(tmp_path / "l.json")]) == 1
    assert "--frames '0,x'" in capsys.readouterr().err
    assert main(["label", str(_video(dive)), "--frames", "0,500", "--out", str(tmp_path / "l.json")]) == 1
    assert "[500]" in capsys.readouterr().err


@pytest.mark.slow  # ~40 s of CPU: compiles the fit, the hard path and the figures
def test_tune_gabor_from_csv_labels_on_a_video(dive, tmp_path, capsys):
    from fishtrack.synth import load_truth_masks
    from fishtrack_jax import features

    masks = load_truth_masks(dive)
    rows = ["frame,x,y,w,h,label"]
    for i in (0, 3, 6, 9):
        ys, xs = np.nonzero(masks[i])
        rows.append(f"{i},{xs.min()},{ys.min()},{xs.max() - xs.min() + 1},"
                    f"{ys.max() - ys.min() + 1},fish")
    (tmp_path / "labels.csv").write_text("\n".join(rows) + "\n")
    out = tmp_path / "gabor.json"
    rc = main(["tune-gabor", str(_video(dive)), "--labels", str(tmp_path / "labels.csv"),
               "--out", str(out), "--max-steps", "4"])
    printed = capsys.readouterr().out
    assert rc == 0, printed
    assert "held-out, tuned preset: detection" in printed and "held-out, fitted:" in printed
    doc = json.loads(out.read_text())
    preset = FeatureConfig.tuned()
    written = load_feature_config(out, preset)  # what `run --gabor-config` reads
    assert (written.gabor == preset.gabor) == (doc["kept"] == "start")
    assert doc["heldout_frames"] == [3, 9] and doc["fit_frames"] == [0, 6]
    # The decision, checked against the hard path on the held-out frames.
    cap = cv2.VideoCapture(str(_video(dive)))
    frames = []
    for _ in range(10):
        ok, bgr = cap.read()
        frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    held = np.stack([frames[i] for i in (3, 9)])

    def hits(cfg):  # a valid position inside the fish mask's bounding box
        obs = features.extract_features(held, cfg)
        n = 0
        for (x, y), ok, i in zip(np.asarray(obs.position_xy), np.asarray(obs.valid), (3, 9)):
            ys, xs = np.nonzero(masks[i])
            n += bool(ok and xs.min() <= x <= xs.max() and ys.min() <= y <= ys.max())
        return n

    fitted = load_feature_config(out, preset)
    if doc["kept"] == "fitted":
        assert hits(fitted) > hits(preset)
    for name in ("gabor_kernels.png", "gabor_response.png"):
        img = cv2.imread(str(tmp_path / name))
        assert img is not None and img.size > 0


def test_tune_gabor_bad_labels_name_the_file(dive, tmp_path, capsys):
    (tmp_path / "l.csv").write_text("frame,x,y,w,h\n0,1,2,3\n")
    assert main(["tune-gabor", str(_video(dive)), "--labels", str(tmp_path / "l.csv"),
                 "--out", str(tmp_path / "g.json")]) == 1
    assert "l.csv: line 2" in capsys.readouterr().err
    (tmp_path / "one.csv").write_text("frame,x,y,w,h\n0,1,2,3,4\n")
    assert main(["tune-gabor", str(_video(dive)), "--labels", str(tmp_path / "one.csv"),
                 "--out", str(tmp_path / "g.json")]) == 1
    assert "need at least 2 labelled frames with a fish" in capsys.readouterr().err
    assert main(["tune-gabor", str(_video(dive)), "--out", str(tmp_path / "g.json")]) == 1
    assert "a video needs --labels" in capsys.readouterr().err
