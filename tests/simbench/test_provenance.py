"""Dataset keys know what produced the frames (simbench.provenance)."""
import pytest

from scenes.scenario import scenario_from_dict
from simbench import provenance as P

SRC = '''"""Module docstring."""
import numpy as np


def psf(r):
    """The kernel."""
    # a comment
    return np.exp(-r * r)
'''


def test_code_fingerprint_ignores_comments_docstrings_and_layout_but_not_code():
    base = P.code_fingerprint(SRC)
    edited = SRC.replace("# a comment", "# another comment").replace('"""The kernel."""',
                                                                   '"""The Gaussian kernel."""')
    assert P.code_fingerprint(edited) == base
    assert P.code_fingerprint(SRC.replace("return np.exp(-r * r)", "return np.exp(-r*r)")) == base
    assert P.code_fingerprint(SRC.replace("-r * r", "-2 * r * r")) != base
    assert P.code_fingerprint(SRC.replace("def psf(r):", "def psf(r, s=1):")) != base


def test_renderer_fingerprint_follows_the_frame_shaping_code_and_the_versions(monkeypatch):
    a = P.renderer_fingerprint(variant="llvm_ad_mono")
    assert set(a) == {"code", "mitsuba", "drjit", "variant", "meshes"} and len(a["code"]) == 16
    assert a["mitsuba"] != "absent" and a["drjit"] != "absent"
    assert set(a["meshes"]) == set(P.MESH_LIBRARIES) and "absent" not in a["meshes"].values()
    assert P.renderer_fingerprint(variant="llvm_ad_mono") == a          # stable
    assert P.renderer_fingerprint(variant="cuda_ad_mono")["code"] == a["code"]
    real = P._module_source

    def edited(name):
        src = real(name)
        return src + "\nX_PLANTED = 1\n" if name == "simbench.imaging" else src
    monkeypatch.setattr(P, "_module_source", edited)
    assert P.renderer_fingerprint(variant="llvm_ad_mono")["code"] != a["code"]
    assert "simbench.imaging" in P.FRAME_CODE and "scenes.camera" in P.FRAME_CODE

    def validation_edited(name):     # not frame-shaping code: the key stays
        src = real(name)
        if name == "scenes.scenario":
            src = src.replace("def scenario_from_dict(", "def _unused():\n    pass\n\n\n"
                              "def scenario_from_dict(")
        return src
    monkeypatch.setattr(P, "_module_source", validation_edited)
    assert P.renderer_fingerprint(variant="llvm_ad_mono")["code"] == a["code"]

    def poses_edited(name):
        src = real(name)
        return src.replace("t_s = np.arange(n) / fps", "t_s = np.arange(n) / fps + 0.0") \
            if name == "scenes.scenario" else src
    monkeypatch.setattr(P, "_module_source", poses_edited)
    assert P.renderer_fingerprint(variant="llvm_ad_mono")["code"] != a["code"]


def test_a_subset_of_a_module_counts_its_named_definitions_and_top_level_statements():
    src = "import numpy as np\nK = 2\n\n\ndef a():\n    return 1\n\n\ndef b():\n    return 2\n"
    only_a = P.code_fingerprint(src, ("a",))
    assert P.code_fingerprint(src.replace("return 2", "return 3"), ("a",)) == only_a
    assert P.code_fingerprint(src.replace("return 1", "return 3"), ("a",)) != only_a
    assert P.code_fingerprint(src.replace("K = 2", "K = 3"), ("a",)) != only_a
    with pytest.raises(ValueError, match="no top-level c"):
        P.code_fingerprint(src, ("c",))


def test_dataset_key_changes_with_the_scenario_and_with_the_renderer():
    sc = scenario_from_dict({"name": "k", "camera": {"width": 32, "height": 24},
                             "optics": {"magnification": 8.0}}).to_dict()
    other = dict(sc, seed=5)
    r = {"code": "0" * 16, "mitsuba": "3.9.1", "drjit": "1.5.0", "variant": "llvm_ad_mono"}
    k = P.dataset_key(sc, r)
    assert len(k) == 12 and P.dataset_key(sc, dict(r)) == k
    assert P.dataset_key(other, r) != k
    for field, value in (("code", "1" * 16), ("mitsuba", "3.9.2"), ("drjit", "1.6.0"),
                         ("variant", "cuda_ad_mono"), ("meshes", {"manifold3d": "4.0.1"})):
        assert P.dataset_key(sc, {**r, field: value}) != k, field


def test_a_dataset_of_another_renderer_is_not_resumed(tmp_path):
    pytest.importorskip("mitsuba")
    from simbench.dataset import DatasetError, DatasetWriter
    from simbench.render import dataset_manifest
    sc = scenario_from_dict({"name": "k", "frames": 2, "camera": {"width": 32, "height": 24},
                             "optics": {"magnification": 8.0}})
    m = dataset_manifest(sc)
    DatasetWriter(tmp_path / "ds", m, sc.microscope, sc.model)
    m2 = {**m, "renderer": {**m["renderer"], "code": "f" * 16}}
    with pytest.raises(DatasetError, match=r"another dataset \(renderer differs in renderer\.code"):
        DatasetWriter(tmp_path / "ds", m2, sc.microscope, sc.model)
    DatasetWriter(tmp_path / "ds", m, sc.microscope, sc.model)           # the same one resumes


def _tiny(frames=3):
    return scenario_from_dict({"name": "k", "frames": frames, "camera": {"width": 32, "height": 24},
                               "optics": {"magnification": 8.0},
                               "render": {"spp": 2, "camera_noise": False}})


def test_a_worker_rendering_other_code_than_its_parent_writes_nothing(tmp_path, monkeypatch):
    """The parent's renderer is read once (process_renderer); a spawned worker reads the
    files anew. Where the two differ (here the parent's is forged, as if the files had
    been edited after it started), no frame of the worker is written."""
    pytest.importorskip("mitsuba")
    from simbench.dataset import DatasetError
    from simbench.render import render_dataset
    real = P.process_renderer()
    monkeypatch.setitem(P._PROCESS, "renderer", {**real, "code": "e" * 16})
    with pytest.raises(DatasetError, match="a render worker runs renderer code"):
        render_dataset(_tiny(), tmp_path / "ds", workers=2, progress=False, noise_check=False)
    assert not list((tmp_path / "ds" / "frames").glob("*.png"))


def test_the_cache_refuses_frames_its_key_does_not_describe(tmp_path):
    pytest.importorskip("mitsuba")
    import json
    from simbench.dataset import DatasetError
    from simbench.experiments import cached_dataset
    ds = cached_dataset(_tiny(2), tmp_path, workers=1, progress=False)
    assert cached_dataset(_tiny(2), tmp_path, workers=1, progress=False).root == ds.root
    m = json.loads((ds.root / "manifest.json").read_text())
    m["renderer"]["code"] = "d" * 16
    (ds.root / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match=r"another renderer than its key says \(renderer\.code"):
        cached_dataset(_tiny(2), tmp_path, workers=1, progress=False)
