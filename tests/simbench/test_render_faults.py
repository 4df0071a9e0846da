"""A faulted scenario rendered end to end: the dataset gives the estimator the nominal world
(the CAD, the commanded stage) and the ground truth the true one (the printed part, where
the stage was)."""
import numpy as np
import pytest

from scenes.camera import project
from scenes.scenario import scenario_from_dict

pytest.importorskip("mitsuba")
from simbench.render import render_dataset  # noqa: E402


def test_dataset_of_a_faulted_scenario(tmp_path):
    d = {"name": "tiny-faults", "seed": 11, "frames": 3, "fps": 10.0,
         "camera": {"width": 48, "height": 40}, "optics": {"magnification": 15.0},
         "stage": {"kind": "ramp", "start": -2.0, "end": 2.0, "duration_s": 0.2},
         "render": {"spp": 4},
         "faults": {"part": {"shrink_pct": 4.0}, "stage": {"gain_error_pct": 5.0},
                    "lamp": {"flicker_pct": 2.0}}}
    sc = scenario_from_dict(d)
    ds = render_dataset(sc, tmp_path / "ds", workers=1, progress=False, noise_check=False)
    # the estimator's side: the CAD and the commanded positions
    assert np.array_equal(ds.model.feature_points, sc.cad.feature_points)
    assert not np.allclose(ds.model.feature_points, sc.model.feature_points)
    commanded = np.array([-2.0, 0.0, 2.0])
    assert np.allclose(ds.stage_log.stage_z, commanded, rtol=0, atol=1e-12)
    # the truth's: where the stage was and where the printed part's features were
    gt = ds.ground_truth
    assert np.allclose(gt.stage_z, 1.05 * commanded, rtol=0, atol=1e-12)
    uv = project(sc.model.feature_points, gt.R[2], gt.t[2], sc.microscope)
    assert np.allclose(gt.feature_uv[2], uv, rtol=0, atol=1e-9)
    assert ds.scenario["faults"] == d["faults"]
