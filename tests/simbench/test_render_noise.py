"""The Monte Carlo noise check (simbench.render.estimate_mc_noise) with several seed pairs:
its scatter over repeated calls falls with the number of pairs and its standard error is
honest, on a synthetic renderer with known noise and on tiny renders."""
import numpy as np
import pytest

from scenes.errors import ConfigError
from scenes.scenario import scenario_from_dict

pytest.importorskip("mitsuba")
from simbench.render import (FrameRenderer, STREAM_CAMERA, default_noise_pairs,  # noqa: E402
                             estimate_mc_noise, frame_seed, noise_pair_streams, render_dataset)


def scenario(frames=1, **render):
    return scenario_from_dict({"name": "noise", "seed": 21, "frames": frames,
                               "camera": {"width": 48, "height": 40},
                               "optics": {"magnification": 15.0},
                               "stage": {"kind": "hold", "value": 0.0},
                               "render": {"spp": 16, **render}})


class KnownNoise:
    """Stands in for a FrameRenderer: a dark disk (radius 12 px) on the background plus
    Gaussian noise of known standard deviation, SIGMA_OBJ within 15 px of the centre (the
    object class: the disk, its smoothing margin less the 2 px dilation, ~14 px), SIGMA_BG
    outside (the background class starts ~16 px out); each image seeded by (scenario seed,
    frame, stream) like the real one."""

    SIGMA_BG, SIGMA_OBJ = 0.05, 0.10

    def __init__(self, sc):
        self.scenario = sc
        self.background = 2.0
        H, W = 40, 48
        yy, xx = np.mgrid[0:H, 0:W]
        self.disk = (yy - 20) ** 2 + (xx - 24) ** 2 < 12 ** 2
        self.mean = np.where(self.disk, 0.5, 1.0)
        self.sigma = np.where((yy - 20) ** 2 + (xx - 24) ** 2 < 15 ** 2, self.SIGMA_OBJ,
                              self.SIGMA_BG)

    def radiance(self, i, stream=0):
        rng = np.random.default_rng(frame_seed(self.scenario.seed, i, stream))
        return (self.background * (self.mean + self.sigma * rng.standard_normal(self.mean.shape))
                ).astype(np.float32)

    def optical(self, radiance):
        return radiance


def scatter(renderer, key, pairs, calls, first=0):
    res = [estimate_mc_noise(renderer, first + i, pairs=pairs) for i in range(calls)]
    est = np.array([r[key] for r in res], dtype=float)
    se = np.array([r[key + "_se"] if r[key + "_se"] is not None else np.nan for r in res])
    return est, se, res


def test_seed_pairs_use_distinct_streams():
    streams = [s for j in range(64) for s in noise_pair_streams(j)]
    assert len(set(streams)) == len(streams)
    assert noise_pair_streams(0) == (0, 2)               # the single pair of older manifests
    seeds = {frame_seed(3, 5, s) for s in streams} | {frame_seed(3, 5, STREAM_CAMERA)}
    assert len(seeds) == len(streams) + 1


def test_known_noise_is_recovered_with_an_honest_standard_error():
    """Synthetic renderer, 160 calls: the estimate is the true sigma, its scatter over calls
    is the reported standard error, and 4 pairs scatter half as much as 1."""
    r = KnownNoise(scenario(frames=1000))
    for key, sigma in (("mc_noise_background", KnownNoise.SIGMA_BG),
                       ("mc_noise_object", KnownNoise.SIGMA_OBJ)):
        e4, se4, res = scatter(r, key, 4, 160)
        e1, se1, _ = scatter(r, key, 1, 160, first=500)
        assert res[0]["n_pairs"] == 4 and len(res[0][key + "_per_pair"]) == 4
        assert np.isnan(se1).all()                        # no error from one pair
        assert e4.mean() == pytest.approx(sigma, rel=0.01)
        assert e1.mean() == pytest.approx(sigma, rel=0.01)
        shrink = e4.std(ddof=1) / e1.std(ddof=1)
        assert 0.38 < shrink < 0.65, (key, shrink)      # 1 / sqrt(4) = 0.5
        ratio = e4.std(ddof=1) / np.sqrt(np.mean(se4 ** 2))
        assert 0.8 < ratio < 1.25, (key, ratio)


def test_more_pairs_scatter_less_on_a_tiny_render():
    """A 48x40 brightfield render (no reflections, no pilot, no pixel tiles: near-Gaussian,
    independent pupil noise), 12 calls of each: 4 pairs scatter less than 1 (ideal 0.5; measured 0.25-0.51 over six
    seed sets) and the reported standard error matches the scatter (0.5-1.2 measured)."""
    sc = scenario(frames=24, integrator="brightfield",
                  integrator_options={"pilot": False, "reflection": "none",
                                      "pupil_tile": 1})
    r = FrameRenderer(sc)
    key = "mc_noise_object"
    e4, se4, res = scatter(r, key, 4, 12)
    e1, _, _ = scatter(r, key, 1, 12, first=12)
    assert res[0]["object_pixels"] > 500
    assert e4.mean() == pytest.approx(e1.mean(), rel=0.05)
    shrink = e4.std(ddof=1) / e1.std(ddof=1)
    assert shrink < 0.75, shrink
    ratio = e4.std(ddof=1) / np.sqrt(np.mean(se4 ** 2))
    assert 0.4 < ratio < 2.5, ratio
    # the per-pair values are independent draws, not one render repeated
    per = np.array([x[key + "_per_pair"] for x in res])
    assert np.all(per.std(axis=1) > 0)


def test_one_pair_reproduces_the_single_pair_check():
    """pairs = 1 is the check of manifests before n_pairs: the frame against STREAM_NOISE_CHECK."""
    r = FrameRenderer(scenario(spp=4))
    n = estimate_mc_noise(r, 0, pairs=1)
    assert n["n_pairs"] == 1 and n["mc_noise_object_se"] is None
    a = r.optical(r.radiance(0)).astype(np.float64)
    b = r.optical(r.radiance(0, noise_pair_streams(0)[1]))
    from scipy import ndimage
    mean = 0.5 * (a + b) / r.background
    is_bg = np.abs(ndimage.uniform_filter(mean, 9) - 1.0) < 0.02
    is_obj = ~ndimage.binary_dilation(is_bg, iterations=2)
    diff = (a - b) / r.background
    assert n["mc_noise_object"] == pytest.approx(np.std(diff[is_obj]) / np.sqrt(2), rel=1e-12)
    assert n["mc_noise_background"] == pytest.approx(np.std(diff[is_bg]) / np.sqrt(2), rel=1e-12)
    # the frame's own radiance, given, is the first render of pair 0
    assert estimate_mc_noise(r, 0, radiance=r.radiance(0), pairs=1) == n


def test_dataset_records_the_pairs_and_rejects_bad_counts(tmp_path):
    assert [default_noise_pairs(f) for f in (1, 6, 39, 40, 60, 100, 1000)] == [1, 1, 1, 2, 3, 4, 4]
    sc = scenario(frames=2, spp=4)
    ds = render_dataset(sc, tmp_path / "d", workers=1, progress=False, noise_pairs=3)
    n = ds.manifest["noise"]
    assert n["n_pairs"] == 3 and len(n["mc_noise_object_per_pair"]) == 3
    assert n["mc_noise_object_se"] > 0 and n["mc_noise_background_se"] > 0
    assert ds.manifest["n_frames"] == 2
    for bad in (0, 2.0, True, "3", 10 ** 6):
        with pytest.raises(ConfigError) as e:
            render_dataset(sc, tmp_path / "bad", workers=1, progress=False, noise_pairs=bad)
        assert e.value.field == "noise_pairs"
        assert not (tmp_path / "bad").exists()          # nothing rendered on bad input
    with pytest.raises(ConfigError, match="pairs"):
        estimate_mc_noise(FrameRenderer(sc), 0, pairs=0)
