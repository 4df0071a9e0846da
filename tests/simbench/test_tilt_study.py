"""tools/tilt_study.py end to end on a tiny rendered dataset (plumbing: the table, the figure)."""
import importlib.util
from pathlib import Path

import pytest

from scenes.scenario import scenario_from_dict

pytest.importorskip("mitsuba")
from simbench.render import render_dataset  # noqa: E402

TOOL = Path(__file__).resolve().parents[2] / "tools" / "tilt_study.py"


def test_tilt_study_writes_its_table_and_figure(tmp_path):
    sc = scenario_from_dict({"name": "tilt", "seed": 3, "frames": 3, "fps": 10.0,
                             "camera": {"width": 96, "height": 72}, "optics": {"magnification": 20.0},
                             "sample": {"substrate": False},
                             "stage": {"kind": "hold", "value": 2.0},
                             "motion": {"kind": "random6dof", "xy_um": 0.5, "z_um": 0.0, "tilt_deg": 6.0,
                                        "spin_deg": 5.0, "max_frequency_hz": 0.5},
                             "render": {"spp": 4, "integrator": "brightfield"}})
    ds = render_dataset(sc, tmp_path / "ds", workers=1, progress=False, noise_check=False)
    spec = importlib.util.spec_from_file_location("tilt_study", TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.main([str(ds.root), "--every", "1", "--out", str(tmp_path / "out")])
    text = (tmp_path / "out" / "tilt.md").read_text()
    rows = [ln for ln in text.splitlines() if ln.startswith("| ") and ln[2].isdigit()]
    assert len(rows) == 3
    assert "Accepted on" in text and (tmp_path / "out" / "tilt_error.png").stat().st_size > 1000
