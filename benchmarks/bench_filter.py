"""Filtering + smoothing a one-hour recording's measurements, JAX (one lax.scan) vs filterpy.

Run: ``python -m benchmarks.bench_filter``. Writes ``benchmarks/results/filter.json``.

Input: a synthetic one-hour dive (``fishtrack_jax.estimation.simulate_dive``): 108,000 video
frames at 30 Hz (pixel position + monocular range) and one sonar contact per 4 s sweep
(≈ 900), merged into one time-sorted stream of ≈ 108,900 rows. fishtrack: ``ekf_filter`` +
``rts_smooth`` (float32, jit-compiled; compile time reported apart) for the body-frame
constant-velocity model (``model="cv"``, the model filterpy runs) and the default
``"cv_image"`` model. Peer: filterpy's ``ExtendedKalmanFilter`` predict/update loop on the same
rows with numpy measurement functions and Jacobians, and ``KalmanFilter.rts_smoother`` on its
output (float64). If the peer's extrapolated time for all rows exceeds 120 s it is timed on a
slice and extrapolated linearly (the JSON says so).
"""

from __future__ import annotations

import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, KalmanFilter

from benchmarks._common import QUICK, time_call, write_result
from fishtrack.core.config import FusionConfig
from fishtrack_jax import estimation as E

SECONDS = 3600.0
SLICE_ROWS = 10_000
MAX_PEER_S = 120.0
if QUICK:  # a smoke run: two minutes of dive, the peer timed on a slice
    SECONDS, SLICE_ROWS, MAX_PEER_S = 120.0, 1_000, 5.0


def _np_models(focal, cx, cy, cam_t, son_t):
    def h(x, kind):
        if kind == E.KIND_SONAR:
            p = x[:3] - son_t
            return np.array([math.sqrt(p @ p), math.atan2(p[1], p[0])])
        p = x[:3] - cam_t
        out = [cx + focal * p[1] / p[0], cy + focal * p[2] / p[0]]
        return np.array(out + ([p[0] * math.exp(-x[6])] if kind == E.KIND_CAMERA_RANGE else []))

    def jac(x, kind):
        j = np.zeros((3 if kind == E.KIND_CAMERA_RANGE else 2, 7))
        if kind == E.KIND_SONAR:
            p = x[:3] - son_t
            rho, r2 = math.sqrt(p @ p), p[0] ** 2 + p[1] ** 2
            j[0, :3] = p / rho
            j[1, :3] = (-p[1] / r2, p[0] / r2, 0.0)
        else:
            X, Y, Z = x[:3] - cam_t
            j[0, :3] = (-focal * Y / X ** 2, focal / X, 0.0)
            j[1, :3] = (-focal * Z / X ** 2, 0.0, focal / X)
            if kind == E.KIND_CAMERA_RANGE:  # D = X_c e^(−s), s the log fish-size scale
                j[2, 0] = math.exp(-x[6])
                j[2, 6] = -X * math.exp(-x[6])
        return j
    return h, jac


def _wrap_residual(a, b):
    y = a - b
    y[1] = (y[1] + math.pi) % (2 * math.pi) - math.pi
    return y


def filterpy_run(stream_np, x0, p0, q, h, jac, n_rows):
    t, kind, z, r, ok = stream_np
    ekf = ExtendedKalmanFilter(dim_x=7, dim_z=3)
    ekf.x, ekf.P = x0.copy(), p0.copy()
    xs, ps, fs, qs = (np.empty((n_rows, 7)), np.empty((n_rows, 7, 7)), np.empty((n_rows, 7, 7)),
                      np.empty((n_rows, 7, 7)))
    clock = t[0]
    eye = np.eye(3)
    t0 = time.perf_counter()
    for k in range(n_rows):
        dt = max(t[k] - clock, 0.0)
        clock = t[k]
        f = np.eye(7)
        f[:3, 3:6] = dt * eye
        qm = np.zeros((7, 7))
        qm[:6, :6] = q * np.block([[dt ** 3 / 3 * eye, dt ** 2 / 2 * eye], [dt ** 2 / 2 * eye, dt * eye]])
        ekf.F, ekf.Q = f, qm
        ekf.predict()
        if ok[k]:
            kk = int(kind[k])
            m = 3 if kk == E.KIND_CAMERA_RANGE else 2
            ekf.update(z[k, :m], jac, h, R=r[k, :m, :m], args=(kk,), hx_args=(kk,),
                       residual=_wrap_residual if kk == E.KIND_SONAR else np.subtract)
        xs[k], ps[k], fs[k], qs[k] = ekf.x, ekf.P, f, qm
    t_filter = time.perf_counter() - t0
    kf = KalmanFilter(dim_x=6, dim_z=3)
    t0 = time.perf_counter()
    kf.rts_smoother(xs, ps, fs, qs)
    t_smooth = time.perf_counter() - t0
    return xs, t_filter, t_smooth


def main() -> None:
    d = E.simulate_dive(SECONDS, seed=0)
    g = E.make_geometry(d.focal_px, d.cx, d.cy)
    stream = E.build_stream(d.video_times, d.video_xy, d.video_valid, d.sonar_times, d.sonar_range,
                            d.sonar_bearing, mono_range=d.mono_range, mono_range_var=d.mono_range_var_pixel)
    n = int(stream.times.shape[0])
    results = {"frames": int(d.video_times.size), "sonar_contacts": int(d.sonar_times.size), "rows": n,
               "jax": {}, "peer": "filterpy.kalman.ExtendedKalmanFilter loop + KalmanFilter.rts_smoother"}
    for model, tau in (("cv", None), ("cv_image", 4.0), ("ct", None)):
        cfg = FusionConfig(motion_model=model, velocity_tau_s=tau, use_gate=False)
        params = E.params_from_config(cfg)
        x0, p0 = E.initial_state(g, cfg)

        def filt():
            return E.ekf_filter(stream, g, params, x0, p0, use_gate=False, model=model, velocity_tau_s=tau)

        t0 = time.perf_counter()
        out = jax.block_until_ready(filt())
        sm = jax.block_until_ready(E.rts_smooth(out))
        compile_s = time.perf_counter() - t0
        tf = time_call(filt, repeats=3, block=jax.block_until_ready)
        ts = time_call(lambda: E.rts_smooth(out), repeats=3, block=jax.block_until_ready)
        results["jax"][model] = {"first_call_incl_compile_s": compile_s, "filter_s": tf["median_s"],
                                 "smooth_s": ts["median_s"], "total_s": tf["median_s"] + ts["median_s"],
                                 "rows_per_s": n / (tf["median_s"] + ts["median_s"]),
                                 "finite": bool(np.all(np.isfinite(np.asarray(sm.x))))}
        if model == "cv":
            jax_cv_x = np.asarray(out.x)
        print(model, results["jax"][model])

    cfg = FusionConfig(motion_model="cv", velocity_tau_s=None)
    x0, p0 = (np.asarray(a, np.float64) for a in E.initial_state(g, cfg))
    h, jac = _np_models(d.focal_px, d.cx, d.cy, np.asarray(d.camera_T), np.asarray(d.sonar_T))
    s_np = tuple(np.asarray(a, np.float64) if a.dtype != jnp.int32 else np.asarray(a)
                 for a in (stream.times, stream.kind, stream.z, stream.R, stream.valid))
    xs, tf_slice, ts_slice = filterpy_run(s_np, x0, p0, cfg.accel_psd_m2ps3, h, jac, SLICE_ROWS)
    est_full = (tf_slice + ts_slice) * n / SLICE_ROWS
    if est_full <= MAX_PEER_S:
        xs, tf_full, ts_full = filterpy_run(s_np, x0, p0, cfg.accel_psd_m2ps3, h, jac, n)
        peer = {"filter_s": tf_full, "smooth_s": ts_full, "total_s": tf_full + ts_full, "extrapolated": False,
                "rows_timed": n}
        cmp_rows = n
    else:
        peer = {"filter_s": tf_slice * n / SLICE_ROWS, "smooth_s": ts_slice * n / SLICE_ROWS,
                "total_s": est_full, "extrapolated": True, "rows_timed": SLICE_ROWS,
                "note": f"timed on the first {SLICE_ROWS} rows and scaled linearly to {n}"}
        cmp_rows = SLICE_ROWS
    results["filterpy"] = peer
    diff = np.abs(jax_cv_x[:cmp_rows, :3] - xs[:cmp_rows, :3])
    results["cv_state_max_abs_diff_m_float32_vs_float64"] = float(np.max(diff))
    results["speedup_vs_filterpy"] = {m: peer["total_s"] / v["total_s"] for m, v in results["jax"].items()}
    print(results["filterpy"], results["speedup_vs_filterpy"])
    # Other work shares this machine's cores; the load says how much (timings inflate with it).
    results["load_average_1_5_15"] = list(os.getloadavg())
    write_result("filter", results)


if __name__ == "__main__":
    main()
