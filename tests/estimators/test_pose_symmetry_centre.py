"""The centre of N-fold symmetry of an object's image (Gauss-Newton on the turned image)."""
import math

import numpy as np
import pytest

from scenes import GearSpec, Microscope, build_gear
from scenes.camera import project
from scenes.geometry import rot_z
from estimators.pose import render_silhouette
from estimators.pose.symmetry_centre import symmetry_centre
from estimators.synthetic import tie_frame

MIC = Microscope()
GEAR = build_gear(GearSpec(height=5.0))
K = MIC.K[0, 0]
ANNULUS = (3.0 * K, 12.0 * K)


def frame_at(xy, spin_deg=0.0, c=3.0, seed=0):
    R = rot_z(math.radians(spin_deg))
    t = np.r_[xy, 0.0]
    cov = render_silhouette(GEAR, R, t, MIC, fill_holes=True, supersample=4, mode="coverage")
    return tie_frame(cov, c=c, seed=seed), project(np.zeros((1, 3)), R, t, MIC)[0]


@pytest.mark.parametrize("xy, spin", [((0.0, 0.0), 0.0), ((1.234, -0.567), 7.0),
                                      ((-2.05, 0.71), 31.0)])
@pytest.mark.parametrize("c", [3.0, -3.0])
def test_finds_the_projected_axis(xy, spin, c):
    """Sub-pixel positions, any spin, either side of focus: the centre is the
    projected axis to a few hundredths of a pixel, from a start 4 px off."""
    f, uv = frame_at(xy, spin, c, seed=3)
    r = symmetry_centre(f, uv + [3.0, -2.5], 8, *ANNULUS)
    assert r.valid, r.reason
    assert np.hypot(*(r.uv - uv)) < 0.06, r.uv - uv
    assert 1 <= r.iterations <= 10 and r.residual < 0.3


def test_asymmetry_raises_the_residual():
    f, uv = frame_at((0.3, 0.2), 4.0, seed=1)
    sym = symmetry_centre(f, uv, 8, *ANNULUS)
    g = f.copy()
    v, u = np.mgrid[:g.shape[0], :g.shape[1]]
    g += 300.0 * np.exp(-((u - uv[0] - 110) ** 2 + (v - uv[1]) ** 2) / (2 * 12.0 ** 2))   # a blob
    asym = symmetry_centre(g, uv, 8, *ANNULUS)
    assert asym.residual > 2 * sym.residual


def test_bad_input():
    f, uv = frame_at((0.0, 0.0))
    assert not symmetry_centre(f, uv, 1, *ANNULUS).valid
    assert "annulus" in symmetry_centre(f, uv, 8, 50.0, 20.0).reason
    assert "beyond the frame" in symmetry_centre(f, (30.0, 240.0), 8, *ANNULUS).reason
    assert "not finite" in symmetry_centre(f, (math.nan, 1.0), 8, *ANNULUS).reason
    blank = np.full(MIC.camera.shape, 1000.0)
    assert "gradient" in symmetry_centre(blank, uv, 8, *ANNULUS).reason
    moved = symmetry_centre(f, uv + [6.0, 0.0], 8, *ANNULUS, max_move_px=1.0)
    assert not moved.valid and "moved" in moved.reason
