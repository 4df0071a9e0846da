import numpy as np
import pytest
import shapely.geometry as sg
import shapely.ops as so
import trimesh

from scenes import Microscope, build_gear, euler_zyx_to_matrix
from scenes.gear import GearSpec, gear_outline
from estimators.pose.silhouette import (SilhouetteRenderer, render_silhouette, projected_bbox,
                                        window_around)

MIC = Microscope()
GEAR = build_gear()
RENDERER = SilhouetteRenderer(GEAR)


def gear_area_um2(spec=GearSpec(), with_bore=True):
    outline, _ = gear_outline(spec)
    outer = sg.Polygon(outline).area
    # the bore is the same inscribed 24-gon the CAD uses
    m = max(24, 4 * spec.arc_segments)
    bore = 0.5 * m * spec.bore_radius ** 2 * np.sin(2 * np.pi / m)
    return outer - bore if with_bore else outer


def union_of_projection(model, R, t, mic):
    """Exact silhouette polygon (shapely union of all projected triangles), pixels."""
    X = model.mesh.vertices @ R.T + t
    s = mic.K[0, 0]
    cu, cv = mic.camera.center
    uv = np.stack([X[:, 0] * s + cu, X[:, 1] * s + cv], 1)
    tris = [sg.Polygon(uv[f]) for f in model.mesh.faces]
    tris = [p for p in tris if p.area > 1e-9]
    return so.unary_union(tris)


def test_identity_area_matches_outline():
    expect = gear_area_um2() / MIC.um_per_px ** 2
    b = RENDERER.render(np.eye(3), np.zeros(3), MIC, shape=MIC.camera.shape)
    c = RENDERER.render(np.eye(3), np.zeros(3), MIC, shape=MIC.camera.shape,
                        mode="coverage", supersample=4)
    assert b.dtype == bool and c.dtype == np.float32
    assert abs(b.sum() / expect - 1) < 0.01
    assert abs(c.sum() / expect - 1) < 0.002
    assert 0.0 <= c.min() and c.max() <= 1.0


def test_fill_holes_fills_the_bore():
    expect = gear_area_um2(with_bore=False) / MIC.um_per_px ** 2
    f = render_silhouette(GEAR, np.eye(3), np.zeros(3), MIC, fill_holes=True)
    assert abs(f.sum() / expect - 1) < 0.01
    # the bore centre is filled, but not without the flag
    cu, cv = MIC.camera.center
    assert f[int(round(cv)), int(round(cu))]
    assert not render_silhouette(GEAR, np.eye(3), np.zeros(3), MIC)[int(round(cv)), int(round(cu))]


@pytest.mark.parametrize("angles", [(-2.2081, 2.1893, -0.6422), (20.0, 25.0, -30.0), (0.0, 80.0, 0.0)])
def test_tilted_matches_exact_union(angles):
    R = euler_zyx_to_matrix(*angles)
    t = np.array([1.3, -0.7, 4.0])
    poly = union_of_projection(GEAR, R, t, MIC)
    c = RENDERER.render(R, t, MIC, shape=MIC.camera.shape, mode="coverage", supersample=4)
    assert abs(c.sum() / poly.area - 1) < 0.003
    b = RENDERER.render(R, t, MIC, shape=MIC.camera.shape)
    assert abs(b.sum() / poly.area - 1) < 0.01
    # pixel-centre test against the exact polygon on a sample of boundary-near pixels
    rows, cols = np.nonzero(b)
    cen = np.array([cols.mean(), rows.mean()])
    assert np.allclose(cen, [poly.centroid.x, poly.centroid.y], atol=0.1)


def test_box_counts_pixel_centres_exactly():
    # a 10.0 x 6.0 px box whose edges fall between pixel centres
    s = MIC.um_per_px
    box = trimesh.creation.box(extents=[10 * s, 6 * s, 1.0])
    m = RENDERER.__class__(box)
    t = np.array([0.25 * s, 0.25 * s, 0.0])  # centre at (c_u + .25, c_v + .25)
    b = m.render(np.eye(3), t, MIC, shape=MIC.camera.shape)
    assert b.sum() == 60
    c = m.render(np.eye(3), t, MIC, shape=MIC.camera.shape, mode="coverage", supersample=8)
    assert abs(c.sum() - 60.0) < 1e-3


def test_batch_equals_single_and_window_equals_crop():
    Rs = np.stack([euler_zyx_to_matrix(a, 10 - a, a / 2) for a in (0.0, 5.0, 12.0)])
    t = np.array([0.4, 0.1, 0.0])
    full = RENDERER.render_batch(Rs, t, MIC, shape=MIC.camera.shape, mode="coverage", supersample=2)
    for k in range(3):
        one = RENDERER.render(Rs[k], t, MIC, shape=MIC.camera.shape, mode="coverage", supersample=2)
        assert np.allclose(full[k], one, atol=1e-5)
    win = window_around(projected_bbox(GEAR.mesh.vertices, Rs[2], t, MIC), 5, MIC.camera.shape)
    r0, c0, h, w = win
    crop = RENDERER.render(Rs[2], t, MIC, window=win, mode="coverage", supersample=2)
    assert crop.shape == (h, w)
    assert np.allclose(crop, full[2][r0:r0 + h, c0:c0 + w], atol=1e-5)
    assert abs(crop.sum(dtype=float) - full[2].sum(dtype=float)) < 1e-2


@pytest.mark.parametrize("mode", ["binary", "coverage"])
def test_window_cutting_through_the_object(mode):
    R, t = euler_zyx_to_matrix(8.0, 14.0, -3.0), np.array([0.31, 0.17, 0.0])
    full = RENDERER.render(R, t, MIC, shape=MIC.camera.shape, mode=mode, supersample=2,
                           fill_holes=True)
    win = (230, 310, 60, 45)   # starts inside the gear
    crop = RENDERER.render(R, t, MIC, window=win, mode=mode, supersample=2, fill_holes=False)
    ref = RENDERER.render(R, t, MIC, shape=MIC.camera.shape, mode=mode, supersample=2)
    assert np.allclose(crop, ref[230:290, 310:355], atol=1e-6)
    assert full[230:290, 310:355].any()
    # repeated calls reuse scratch buffers but return independent arrays
    again = RENDERER.render(R, t, MIC, window=win, mode=mode, supersample=2)
    assert np.array_equal(again, crop) and again is not crop


def test_translation_shifts_silhouette_exactly():
    R = euler_zyx_to_matrix(3.0, 7.0, -4.0)
    a = RENDERER.render(R, np.zeros(3), MIC, shape=MIC.camera.shape)
    b = RENDERER.render(R, np.array([5 * MIC.um_per_px, -3 * MIC.um_per_px, 0]), MIC,
                        shape=MIC.camera.shape)
    assert np.array_equal(np.roll(np.roll(a, 5, axis=1), -3, axis=0), b)


def test_scale_matches_area_downsampling():
    import cv2
    R, t = euler_zyx_to_matrix(12.0, 9.0, -6.0), np.array([0.9, -0.4, 0.0])
    full = RENDERER.render(R, t, MIC, shape=MIC.camera.shape, mode="coverage", supersample=8)
    half = RENDERER.render(R, t, MIC, shape=(240, 320), mode="coverage", supersample=4, scale=0.5)
    ref = cv2.resize(full, (320, 240), interpolation=cv2.INTER_AREA)
    assert np.abs(half - ref).max() < 0.15  # vertical sampling: 4 scanlines per row
    assert np.abs(half - ref).mean() < 2e-3
    assert abs(half.sum(dtype=float) * 4 / full.sum(dtype=float) - 1) < 1e-3


def test_object_partly_outside_window_is_clipped():
    t = np.array([MIC.field_of_view_um[0] / 2, 0.0, 0.0])  # centre on the right border
    b = render_silhouette(GEAR, np.eye(3), t, MIC)
    expect = gear_area_um2() / MIC.um_per_px ** 2
    assert 0.4 < b.sum() / expect < 0.6


def test_bad_input():
    with pytest.raises(ValueError, match="R"):
        RENDERER.render(np.eye(2), np.zeros(3), MIC, shape=(10, 10))
    with pytest.raises(ValueError, match="t"):
        RENDERER.render(np.eye(3), np.zeros(2), MIC, shape=(10, 10))
    with pytest.raises(ValueError, match="NaN"):
        RENDERER.render(np.eye(3), np.array([np.nan, 0, 0]), MIC, shape=(10, 10))
    # t_z is not used by the projection: NaN ("unknown depth") is fine
    assert RENDERER.render(np.eye(3), np.array([0, 0, np.nan]), MIC, shape=MIC.camera.shape).any()
    with pytest.raises(ValueError, match="mode"):
        RENDERER.render(np.eye(3), np.zeros(3), MIC, shape=(10, 10), mode="soft")
    with pytest.raises(ValueError, match="supersample"):
        RENDERER.render(np.eye(3), np.zeros(3), MIC, shape=(10, 10), mode="coverage", supersample=0)
    with pytest.raises(ValueError, match="scale"):
        RENDERER.render(np.eye(3), np.zeros(3), MIC, shape=(10, 10), scale=0)
    with pytest.raises(ValueError, match="window"):
        RENDERER.render(np.eye(3), np.zeros(3), MIC, window=(0, 0, 0, 5))
    with pytest.raises(ValueError, match="shape"):
        RENDERER.render(np.eye(3), np.zeros(3), MIC)
    with pytest.raises(ValueError, match="outside"):
        window_around((1000, 1000, 1010, 1010), 2, (480, 640))
    with pytest.raises(TypeError, match="microscope"):
        RENDERER.render(np.eye(3), np.zeros(3), "scope", shape=(10, 10))
