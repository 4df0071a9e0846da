"""Depth from focus for transparent micro-objects (paper sections II-C, II-D).

- :mod:`.gaussians`: the sum-of-Gaussians sharpness model of eq. (4), its
  least-squares fit and the choice of N by an information criterion.
- :mod:`.global_depth`: global depth from whole-frame sharpness (II-C):
  calibration with the split depth z_s and the one-sided inverses, and the
  switching tracker of eqs. (5)-(6).
- :mod:`.local_depth`: local depth of CAD feature points from the sharpness
  of small windows around their projections (II-D), eq. (7).
- :mod:`.phase_side`: the side of focus from the sign of the object's phase
  (ours), calibrated on the same stage scan.
- :mod:`.window_side`: the side of each feature's focus from its window's
  mean grey level (ours), calibrated on the same stage scan.
"""
from .gaussians import (GaussianSumFit, fit_gaussian_sum, gaussian_sum, gaussian_sum_derivative,
                        information_criteria)
from .global_depth import (GlobalDepthCalibration, GlobalDepthEstimate, GlobalDepthTracker,
                           GlobalTrack, calibrate_global, global_sharpness, split_for_start,
                           track_global)
from .local_depth import (HELD, INVALID, OK, PEAK, STATUS_NAMES, UNCALIBRATED,
                          LocalDepthCalibration, LocalDepthEstimate, LocalDepthTracker,
                          WindowShiftResult, calibrate_local, calibrate_local_from_frames,
                          RigidSide,
                          feature_depths, local_sharpness, local_sharpness_series,
                          solve_local_depth, solve_window_shift, windows_inside)
from .focus_offset import FocusOffset, focus_offset
from .phase_side import PhaseSideCalibration, calibrate_phase_side, calibrate_phase_side_from_frames
from .window_side import (WindowSideCue, calibrate_window_side, calibrate_window_side_from_frames,
                          window_mean_deviation)

__all__ = ["GaussianSumFit", "fit_gaussian_sum", "gaussian_sum", "gaussian_sum_derivative",
           "information_criteria", "GlobalDepthCalibration", "GlobalDepthEstimate",
           "GlobalDepthTracker", "GlobalTrack", "calibrate_global", "global_sharpness",
           "track_global", "split_for_start", "OK", "HELD", "PEAK", "INVALID", "UNCALIBRATED", "STATUS_NAMES",
           "LocalDepthCalibration", "LocalDepthEstimate", "LocalDepthTracker",
           "WindowShiftResult", "calibrate_local", "calibrate_local_from_frames",
           "feature_depths", "local_sharpness", "local_sharpness_series", "solve_local_depth",
           "solve_window_shift", "windows_inside", "FocusOffset", "focus_offset", "RigidSide",
           "PhaseSideCalibration", "calibrate_phase_side", "calibrate_phase_side_from_frames",
           "WindowSideCue", "calibrate_window_side", "calibrate_window_side_from_frames",
           "window_mean_deviation"]
