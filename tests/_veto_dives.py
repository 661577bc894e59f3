"""The simulated dive and geometry the sonar-veto tests share (test_fusion_identity,
test_fusion_veto_range, test_fusion_veto_reach): one 20 s EKF-level dive with exact truth
(``estimation.simulate_dive``, seed 3) and its geometry with the sensors' lever arms at zero,
so a contact's column and the video's agree exactly on the fish."""

from __future__ import annotations


def simulated_veto_dive(E):
    return E.simulate_dive(20.0, seed=3)


def zero_lever_geometry(E, d):
    return E.make_geometry(d.focal_px, d.cx, d.cy,
                           camera_mounting=E.mounting(d.camera_T, (0.0, 0.0, 0.0)),
                           sonar_mounting=E.mounting(d.sonar_T, (0.0, 0.0, 0.0)))
