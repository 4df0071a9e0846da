"""The committed wave cross-check report is what its tool writes from its recorded numbers:
results/wave/README.md equals tools/wave_crosscheck.py's report of results/wave/crosscheck.json
(no hand-edited figure, no number the run did not record)."""
import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _tool():
    spec = importlib.util.spec_from_file_location("wave_crosscheck", ROOT / "tools" / "wave_crosscheck.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_committed_report_is_its_tools_report_of_its_numbers():
    summary = json.loads((ROOT / "results" / "wave" / "crosscheck.json").read_text())
    assert (ROOT / "results" / "wave" / "README.md").read_text() == _tool()._report(summary)


def test_the_report_scores_every_estimator_on_every_engines_frames():
    summary = json.loads((ROOT / "results" / "wave" / "crosscheck.json").read_text())
    scores = summary["scores"]
    assert set(scores) == {"global", "local", "tracker", "stack"}
    for name, v in scores.items():
        assert set(v) == {"ray", "wave", "ray scan, wave sequence"}, name
        assert set(_tool().SCORE_KEYS) <= set(v["ray"]), name
