"""The harness: estimator loading, clicks, tracking, estimates I/O, scoring."""
import json

import numpy as np
import pytest

from estimators.protocol import Estimate, load_estimator
from scenes.scenario import scenario_from_dict

pytest.importorskip("mitsuba")
from simbench import harness  # noqa: E402
from simbench.dataset import Dataset  # noqa: E402
from simbench.render import render_dataset  # noqa: E402


class Oracle:
    """A test double that reads the ground truth it is pointed at: scoring it
    must give zero error (the harness itself never hands truth over)."""

    def __init__(self, root):
        self.gt = Dataset(root).ground_truth
        self.i = 0

    def calibrate(self, run):
        return {"frames": len(run.frames)}

    def reset(self, guess):
        self.i = 0

    def estimate(self, frame):
        from scenes.camera import project
        g, i = self.gt, self.i
        self.i += 1
        return Estimate(stage_z=g.stage_z[i], R=g.R[i], t=g.t[i], feature_depth=g.feature_depth[i],
                        uv=project(np.zeros((1, 3)), g.R[i], g.t[i], self.micro)[0])


@pytest.fixture(scope="module")
def tiny_ds(tmp_path_factory):
    d = tmp_path_factory.mktemp("h") / "ds"
    sc = scenario_from_dict({"name": "h", "seed": 5, "frames": 4, "fps": 10.0,
                             "camera": {"width": 64, "height": 48}, "optics": {"magnification": 15.0},
                             "stage": {"kind": "ramp", "start": -3.0, "end": 3.0, "duration_s": 0.3},
                             "render": {"spp": 2}})
    return render_dataset(sc, d, workers=1, progress=False, noise_check=False)


def test_ground_truth_as_estimate_scores_zero(tiny_ds, tmp_path):
    o = Oracle(tiny_ds.root)
    o.micro = tiny_ds.microscope
    r = harness.track(o, tiny_ds, calibration=tiny_ds)
    s = harness.score(r, tiny_ds, tmp_path)
    assert s["depth"]["rmse"] == 0.0
    assert s["xy"]["px"]["rmse"] == 0.0
    assert s["rotation"]["geodesic_sym_deg"]["max"] == 0.0
    assert s["pose"]["mssd_um"]["max"] == 0.0 and s["pose"]["mspd_px"]["max"] == 0.0
    assert "feature_depth" in s and not s["skipped"]
    flat = json.dumps(s)
    assert json.loads(flat)["n_frames"] == 4
    errs = json.loads((tmp_path / "errors.json").read_text())
    assert errs and (tmp_path / "scores.json").is_file()


def test_an_offset_estimate_scores_its_offset(tiny_ds):
    o = Oracle(tiny_ds.root)
    o.micro = tiny_ds.microscope
    r = harness.track(o, tiny_ds)
    r.stage_z = r.stage_z + 0.5
    s = harness.score(r, tiny_ds)
    assert s["depth"]["rmse"] == pytest.approx(0.5)
    assert s["depth"]["bias"] == pytest.approx(0.5)


def test_recorded_standard_errors_are_scored_as_interval_coverage(tiny_ds):
    """An estimate 0.5 um off with a standard error of 0.2 um (2.5 se) misses its 95 %
    interval, one with 0.3 um (1.7 se) holds it; frames without a standard error or flagged
    invalid are not counted."""
    o = Oracle(tiny_ds.root)
    o.micro = tiny_ds.microscope
    r = harness.track(o, tiny_ds)
    r.stage_z = r.stage_z + 0.5
    r.extra = [{"stage_z_se": 0.2, "uv_se": [0.1, 0.1]}, {"stage_z_se": 0.3, "uv_se": [0.1, 0.1]},
               {}, {"stage_z_se": 0.3, "uv_se": [0.1, 0.1]}]
    r.valid = np.array([True, True, True, False])
    s = harness.score(r, tiny_ds)
    assert s["depth"]["interval"]["n"] == 2 and s["depth"]["interval"]["coverage"] == pytest.approx(0.5)
    assert s["xy"]["interval"]["n"] == 4 and s["xy"]["interval"]["coverage"] == 1.0


def test_estimates_csv_round_trip(tiny_ds, tmp_path):
    o = Oracle(tiny_ds.root)
    o.micro = tiny_ds.microscope
    r = harness.track(o, tiny_ds)
    p = harness.write_estimates(r, tmp_path / "estimates.csv")
    back = harness.read_estimates(p)
    assert np.allclose(back.stage_z, r.stage_z) and np.allclose(back.R, r.R)
    assert np.allclose(back.feature_depth, r.feature_depth)
    assert back.feature_names == r.feature_names


def test_clicks_are_noisy_true_positions(tiny_ds):
    c = harness.simulate_clicks(tiny_ds, 0, sigma_px=0.0)
    gt = tiny_ds.frame_truth(0)
    idx = tiny_ds.model.feature_index(c.names)
    assert np.allclose(c.uv, gt.feature_uv[idx]) and len(c.names) == 8
    c1 = harness.simulate_clicks(tiny_ds, 0, sigma_px=1.0, seed=3)
    d = np.linalg.norm(c1.uv - gt.feature_uv[idx], axis=1)
    assert 0 < d.mean() < 3
    with pytest.raises(Exception, match="selects no model feature"):
        harness.simulate_clicks(tiny_ds, 0, pattern="nothing_like_this")


def test_plumbing_global_estimator_end_to_end_or_a_named_calibration_error(tiny_ds, tmp_path):
    """Pipeline plumbing only (a 64x48, 2 spp render is too noisy for accuracy):
    calibration either succeeds or says why, never a crash deep inside."""
    from scenes.errors import ConfigError
    try:
        r = harness.track("estimators.paper:GlobalDepthEstimator", tiny_ds, calibration=tiny_ds)
    except ConfigError as exc:
        assert "calibration" in exc.field
        return
    assert r.stage_z.shape == (4,)


def test_bad_estimator_specs_give_one_line_reasons():
    with pytest.raises(ImportError, match="expected 'package.module:ClassName'"):
        load_estimator("nonsense")
    with pytest.raises(ImportError, match="cannot import module"):
        load_estimator("no_such_module_xyz:Thing")
    with pytest.raises(AttributeError, match="has no 'Nope'"):
        load_estimator("estimators.paper:Nope")
    with pytest.raises(TypeError, match="not an Estimator"):
        load_estimator("collections:OrderedDict")


def test_scoring_refuses_a_dataset_without_ground_truth(tiny_ds, tmp_path):
    from simbench.dataset import strip_ground_truth
    from scenes.errors import ConfigError
    stripped = strip_ground_truth(tiny_ds.root, tmp_path / "stripped")
    o = Oracle(tiny_ds.root)
    o.micro = tiny_ds.microscope
    r = harness.track(o, tiny_ds)
    with pytest.raises(ConfigError, match="no ground truth"):
        harness.score(r, stripped)
