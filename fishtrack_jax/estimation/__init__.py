"""State estimation: camera and sonar fused into range, bearing and depth (thesis ch. 5, §6.2).

Modules, one concept each:

* ``image_plane``: centroid of a region or of matched keypoints, image-frame coordinates
  (eq. 5.1–5.5).
* ``camera``: eq. 5.8–5.9 with the axes corrected; plane-distance and slant-range placement;
  bearing from the optical axis.
* ``scaling``: feature-based monocular range and its variance-weighted fusion (eq. 5.10–5.12).
* ``propagation``: Σ = J C Jᵀ with J from ``jax.jacfwd`` (eq. 5.13).
* ``frames``: sensor → body frame with mounting rotations (eq. 5.14).
* ``sensor_models``, ``motion``, ``params``: measurement functions, the motion models
  (constant velocity, nearly-constant turn) with optional Gauss–Markov bias states, the fitted
  parameters.
* ``measurements``: the fixed-shape, time-sorted measurement stream.
* ``hold_last``: the thesis's rule (§5.3.3).
* ``ekf``: extended Kalman filter (``lax.scan``), RTS smoother, per-frame read-out.
* ``chunked``: the same filter and smoother over a long stream in chunks kept in a store
  (on disk in a batch run), not in memory.
* ``diagnostics``: when the fish was last confirmed (lost state), NIS consistency per sensor.
* ``identity``: the video path's positions as tracklets, and the sonar's veto of a tracklet
  on another object (``FusionConfig.video_sonar_veto``).
* ``fitting``: variances by maximising the innovation likelihood (optimistix BFGS).
* ``simulate``: synthetic measurements with exact truth.
"""

from .camera import (bearing_from_optical_axis as bearing_from_optical_axis,
                     elevation_from_optical_axis as elevation_from_optical_axis,
                     offsets_from_plane_distance as offsets_from_plane_distance,
                     point_from_plane_distance as point_from_plane_distance,
                     point_from_slant_range as point_from_slant_range, project as project,
                     ray_direction as ray_direction)
from .ekf import (FLAG_CLOCK_BACKWARDS as FLAG_CLOCK_BACKWARDS, FLAG_GATED as FLAG_GATED,
                  FLAG_INVALID as FLAG_INVALID, FLAG_NAN as FLAG_NAN,
                  SENSOR_CAMERA as SENSOR_CAMERA, SENSOR_MONO as SENSOR_MONO,
                  SENSOR_SONAR as SENSOR_SONAR, FilterOutput as FilterOutput,
                  FrameEstimate as FrameEstimate, SmootherOutput as SmootherOutput,
                  heading_anchor_pixel as heading_anchor_pixel, robust_video_options as robust_video_options,
                  ekf_filter as ekf_filter, frame_estimates as frame_estimates,
                  initial_state as initial_state, rts_smooth as rts_smooth, run_ekf as run_ekf)
from .frames import (Mounting as Mounting, SensorGeometry as SensorGeometry,
                     body_to_sensor as body_to_sensor, make_geometry as make_geometry,
                     mounting as mounting, rotation_from_rpy as rotation_from_rpy,
                     sensor_to_body as sensor_to_body)
from .image_plane import (Centroid as Centroid, from_image_frame as from_image_frame,
                          image_centre as image_centre, keypoint_centroid as keypoint_centroid,
                          region_centroid as region_centroid, to_image_frame as to_image_frame)
from .measurements import (MeasurementStream as MeasurementStream, build_stream as build_stream,
                           pad_stream as pad_stream)
from .motion import (MOTION_MODELS as MOTION_MODELS, SCALE_INDEX as SCALE_INDEX, STATE_DIM as STATE_DIM,
                     TURN_INDEX as TURN_INDEX, StateLayout as StateLayout,
                     ct_transition as ct_transition, cv_process_noise as cv_process_noise,
                     cv_transition as cv_transition, process_noise as process_noise,
                     state_layout as state_layout, state_to_body as state_to_body,
                     transition as transition)
from .params import (FusionParams as FusionParams, chi2_quantile as chi2_quantile,
                     params_from_config as params_from_config)
from .propagation import (camera_state as camera_state,
                          camera_state_function as camera_state_function, propagate as propagate)
from .scaling import (MonocularRange as MonocularRange, fuse_ranges as fuse_ranges,
                      monocular_range as monocular_range, range_from_body as range_from_body,
                      range_from_tail as range_from_tail,
                      scaled_range_variance as scaled_range_variance)
from .sensor_models import (KIND_CAMERA as KIND_CAMERA, KIND_CAMERA_RANGE as KIND_CAMERA_RANGE,
                            KIND_SONAR as KIND_SONAR, M_MAX as M_MAX, camera_h as camera_h,
                            measure_body as measure_body, sonar_h as sonar_h)
from .simulate import (SyntheticDive as SyntheticDive, ar1 as ar1, simulate_dive as simulate_dive,
                       turning_trajectory as turning_trajectory)
from .hold_last import hold_last as hold_last, hold_last_estimates as hold_last_estimates
from .ekf import FLAG_LOW_CONFIDENCE as FLAG_LOW_CONFIDENCE, FLAG_REACQUIRED as FLAG_REACQUIRED
from .diagnostics import (SENSOR_NAMES as SENSOR_NAMES, confirmation_age as confirmation_age,
                          lost_spans as lost_spans, nis_band as nis_band, nis_consistency as nis_consistency,
                          nis_series as nis_series)
from .fitting import (PARAM_NAMES as PARAM_NAMES, FitResult as FitResult, active_params as active_params,
                      apply_variances as apply_variances, config_with_params as config_with_params,
                      fit_variances as fit_variances, negative_log_likelihood as negative_log_likelihood)
from .ekf import FilterCarry as FilterCarry, initial_carry as initial_carry
from .chunked import (ChunkStorage as ChunkStorage, MemoryChunkStorage as MemoryChunkStorage,
                      chunked_filter as chunked_filter, chunked_frame_estimates as chunked_frame_estimates,
                      chunked_smooth as chunked_smooth, run_ekf_chunked as run_ekf_chunked)
from .identity import (VideoIdentity as VideoIdentity, contact_columns as contact_columns,
                       sonar_veto as sonar_veto, video_tracklets as video_tracklets)
