"""FusionConfig from a hand-edited JSON file: strings coerced to the fields' types, clear errors
naming the file and the field."""

import dataclasses
import json
import math

import numpy as np
import pytest

from fishtrack.core.config import FusionConfig
from fishtrack.estimation_io import load_fusion_params, save_fusion_params
from fishtrack_jax import estimation as E


def _write(path, config):
    path.write_text(json.dumps({"format": "fishtrack-fusion-params", "version": 1, "config": config}))
    return path


def test_hand_edited_strings_are_coerced(tmp_path):
    p = _write(tmp_path / "edited.json", {
        "pixel_sd_u_px": "2.5", "pixel_sd_v_px": " 3 ", "use_gate": "false", "pixel_bias": "Yes",
        "velocity_tau_s": "none", "reacquire_after_sonar": "3", "reacquire_after_camera": 12.0,
        "motion_model": "ct", "gate_probability": "0.99"})
    cfg = load_fusion_params(p)
    assert cfg.pixel_sd_u_px == 2.5 and type(cfg.pixel_sd_u_px) is float and cfg.pixel_sd_v_px == 3.0
    assert cfg.use_gate is False and cfg.pixel_bias is True and cfg.velocity_tau_s is None
    assert cfg.reacquire_after_sonar == 3 and type(cfg.reacquire_after_sonar) is int
    assert cfg.reacquire_after_camera == 12 and type(cfg.reacquire_after_camera) is int
    assert cfg.gate_probability == 0.99 and cfg.motion_model == "ct"
    # the coerced config works downstream (it used to fail there: "2.5" ** 2)
    params = E.params_from_config(cfg)
    assert math.isclose(float(params.pixel_var_u), 6.25, rel_tol=1e-6)
    # and round-trips through the writer
    assert load_fusion_params(save_fusion_params(tmp_path / "again.json", cfg)) == cfg
    # numpy scalars (a script's values) are accepted too
    cfg = FusionConfig(reacquire_after_sonar=np.int64(4), use_gate=np.bool_(True), pixel_sd_u_px=np.float32(1.5))
    assert type(cfg.reacquire_after_sonar) is int and cfg.use_gate is True and type(cfg.pixel_sd_u_px) is float


@pytest.mark.parametrize("field, value, message", [
    ("pixel_sd_u_px", "two", "pixel_sd_u_px must be a number, got 'two'"),
    ("pixel_sd_u_px", True, "pixel_sd_u_px must be a number, got True"),
    ("pixel_sd_u_px", [1.0], "pixel_sd_u_px must be a number"),
    ("pixel_sd_u_px", "-1", "pixel_sd_u_px must be positive"),
    ("use_gate", "maybe", "use_gate must be true or false, got 'maybe'"),
    ("use_gate", 2, "use_gate must be true or false, got 2"),
    ("reacquire_after_sonar", "2.5", "reacquire_after_sonar must be an integer, got '2.5'"),
    ("reacquire_after_sonar", "-1", "reacquire_after_sonar must be >= 0"),
    ("velocity_tau_s", "soon", "velocity_tau_s must be a number, got 'soon'"),
    ("motion_model", 3, "motion_model must be a string, got 3"),
    ("motion_model", "turny", "motion_model must be one of"),
])
def test_bad_values_name_the_file_and_the_field(tmp_path, field, value, message):
    p = _write(tmp_path / "bad_values.json", {field: value})
    with pytest.raises(ValueError) as info:
        load_fusion_params(p)
    text = str(info.value)
    assert text.startswith(str(p)) and f"FusionConfig.{field}" in text and message in text, text


def test_from_dict_errors():
    with pytest.raises(ValueError, match=r"^cfg.json: unknown FusionConfig fields \['pixel_sd'\]"):
        FusionConfig.from_dict({"pixel_sd": 1.0}, source="cfg.json")
    with pytest.raises(ValueError, match="must be an object"):
        FusionConfig.from_dict([1, 2], source="cfg.json")
    assert FusionConfig.from_dict({"pixel_sd_u_px": "1e0"}).pixel_sd_u_px == 1.0


def test_sift_tracking_preset_is_video_tracking_with_the_sift_pixel_noise():
    # the SIFT path was not recalibrated with the Gabor path (issue 12): it keeps the white
    # model and the monocular scale the Gabor preset had before
    sift, video = FusionConfig.sift_tracking(), FusionConfig.video_tracking()
    assert sift.pixel_sd == (8.0, 2.5)
    assert not sift.video_outlier_model and sift.mono_range_var_scale == 100.0
    assert dataclasses.replace(sift, pixel_sd_u_px=video.pixel_sd_u_px, pixel_sd_v_px=video.pixel_sd_v_px,
                               mono_range_var_scale=video.mono_range_var_scale,
                               video_outlier_model=video.video_outlier_model,
                               video_sonar_veto=video.video_sonar_veto) == video
    assert video.video_sonar_veto and not sift.video_sonar_veto
    assert FusionConfig.sift_tracking(pixel_sd_v_px=3.0).pixel_sd == (8.0, 3.0)
