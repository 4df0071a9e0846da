"""2-D position, orthographic registration, template orientation, Kalman filter.

Section II-E of the paper, on plain arrays:

- :mod:`.contour`: the object's filled outer contour in a brightfield frame
  and its 2-D reference point (centroid or an inside point).
- :mod:`.contour_offset`: the contour's offset from the object against the
  stage position, from a calibration scan.
- :mod:`.registration`: orthographic 2-D/3-D registration from clicked
  correspondences (eq. 8), with the mirror ambiguity handled.
- :mod:`.silhouette`: fast rasterised CAD silhouettes at a pose.
- :mod:`.orientation`: 3-D orientation by online model-based templates.
- :mod:`.spin`: the rotation about the optical axis from the teeth's
  angular harmonic (where the templates fail on a defocused phase object).
- :mod:`.tilt`: the out-of-plane tilt from the two caps' outlines (a
  two-face image model of the transparent prism; the sign from which
  outline is sharp).
- :mod:`.kalman`: linear Kalman filter (pure functions and a small class).
"""
from .contour import ContourResult, extract_contour, REFERENCE_POINTS
from .contour_offset import ContourOffsetCurve, fit_contour_offset
from .registration import (PoseCandidate, RegistrationResult, register_orthographic, register_features,
                           simulate_clicks, mirror_twin, geodesic_deg)
from .orientation import (OrientationResult, TemplateOrientationEstimator, estimate_orientation,
                          canonical_rotation, symmetric_geodesic_deg, mask_iou)
from .kalman import (KalmanPrediction, KalmanUpdate, predict, update, KalmanFilter, FilterResult,
                     rts_smoother, LinearGaussianModel, constant_velocity_model,
                     pose_constant_velocity_model, pose_to_measurement, state_to_pose, recentre,
                     Pose, PoseChart)
from .silhouette import SilhouetteRenderer, render_silhouette, projected_bbox, window_around
from .spin import SpinMeasurement, measure_spin, symmetry_order
from .tilt import TiltResult, TwoFaceTilt

__all__ = ["ContourResult", "extract_contour", "REFERENCE_POINTS",
           "ContourOffsetCurve", "fit_contour_offset",
           "PoseCandidate", "RegistrationResult", "register_orthographic", "register_features",
           "simulate_clicks",
           "mirror_twin", "geodesic_deg",
           "OrientationResult", "TemplateOrientationEstimator", "estimate_orientation",
           "canonical_rotation", "symmetric_geodesic_deg", "mask_iou",
           "KalmanPrediction", "KalmanUpdate", "predict", "update", "KalmanFilter", "FilterResult",
           "rts_smoother", "LinearGaussianModel", "constant_velocity_model",
           "pose_constant_velocity_model", "pose_to_measurement", "state_to_pose", "recentre",
           "Pose", "PoseChart",
           "SilhouetteRenderer", "render_silhouette", "projected_bbox", "window_around",
           "SpinMeasurement", "measure_spin", "symmetry_order", "TiltResult", "TwoFaceTilt"]
