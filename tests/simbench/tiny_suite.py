"""The tiny rendered suite of the regression and robustness tests (one flat scene)."""

# 40 frames: seven blocks of six for the bootstrap; 96x72 px renders in seconds
TINY = """
name = "tiny"
description = "one tiny flat scene"
click_seeds = 2
[defaults]
camera = { width = 96, height = 72 }
optics = { magnification = 20.0 }
render = { spp = 16, camera_noise = false }
[[scene]]
name = "flat"
calibration = { preset = "calibration", frames = 27 }
sequence = { preset = "global-triangle", frames = 40, stage = { center = 8.8 } }
floors = { depth_rmse_um = 0.5 }
"""
