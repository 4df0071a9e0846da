"""What produced a dataset's frames: the renderer's fingerprint and the cache key.

A cached dataset is reused only if it was rendered from the same resolved
scenario *by the same renderer*. The renderer is the code that shapes frames
(:data:`FRAME_CODE`: the Mitsuba scene, the telecentric sensor, the
integrator, the PSF and the camera model, the lamp and camera faults, the frame
renderer, the poses of a scenario, the trajectories, the faults and the CAD) plus the Mitsuba and Dr.Jit versions
and the variant (``llvm_*`` and ``cuda_*`` frames differ in their last bits).
The code enters as a sha256 of its syntax tree with the docstrings removed,
so editing a comment, a docstring, a scenario file's validation or the render
orchestration keeps the caches, and any change to the frame-shaping code
renders anew. That errs on the safe side: a refactor of that code that keeps
every frame bit for bit also re-renders.
"""
from __future__ import annotations

import ast
import hashlib
import importlib.metadata
import importlib.util
import json
from pathlib import Path

__all__ = ["FRAME_CODE", "SCENE_CODE", "MESH_LIBRARIES", "code_fingerprint", "renderer_fingerprint", "process_renderer",
           "dataset_key"]

#: the code that shapes a rendered frame or its ground truth: module -> the top-level
#: functions and classes that do (None: the whole module). A module's top-level
#: assignments and imports always count. The validation of a scenario file and the
#: orchestration of a render (worker pools, resume, the CLI) do not shape frames:
#: editing them keeps the caches.
#: the part of it in ``scenes`` (the object, the optics' description, the poses, the faults),
#: which every engine shares (simbench.wave.dataset.WAVE_CODE has it too)
SCENE_CODE = {
    "scenes.gear": None, "scenes.model": None, "scenes.camera": None, "scenes.geometry": None,
    "scenes.trajectory": None, "scenes.faults": None, "scenes.striations": None,
    # the scenario's classes, and the option checks the integrator reads its values through
    "scenes.scenario": ("RenderSettings", "SampleSettings", "FramePoses", "Scenario", "IntegratorOption",
                        "_int_in", "_real_in", "_one_of", "_off_or_int_in", "_boolean"),
    "scenes.errors": ("is_int", "is_real", "real_in"),
}
FRAME_CODE = {
    "simbench.backend": None, "simbench.scene": None, "simbench.sensor": None,
    "simbench.integrator": None, "simbench.imaging": None, "simbench.exposure": None,
    "simbench.render": ("frame_seed", "frame_truth", "FrameRenderer", "_visitor_mesh"),
    **SCENE_CODE,
}

#: the libraries whose results shape the object's mesh (extrusion, triangulation, the
#: slide's union, a printed part's rounding), recorded beside Mitsuba's and Dr.Jit's
MESH_LIBRARIES = ("trimesh", "shapely", "manifold3d")


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return tree


_DEFS = (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)


def code_fingerprint(source: str, names=None) -> str:
    """sha256 of Python ``source`` as code: comments, docstrings and layout left out.

    ``names``: only these top-level functions and classes (and every top-level
    statement that is not a function or class); None: the whole module.
    """
    tree = _strip_docstrings(ast.parse(source))
    if names is not None:
        missing = set(names) - {n.name for n in tree.body if isinstance(n, _DEFS)}
        if missing:
            raise ValueError(f"code_fingerprint: no top-level {', '.join(sorted(missing))}")
        tree.body = [n for n in tree.body if not isinstance(n, _DEFS) or n.name in names]
    return hashlib.sha256(ast.dump(tree, annotate_fields=False).encode()).hexdigest()


def _module_source(name: str) -> str:
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.origin:
        raise ImportError(f"module {name} (one of simbench.provenance.FRAME_CODE) not found")
    return Path(spec.origin).read_text(encoding="utf-8")


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "absent"


def renderer_fingerprint(variant: str | None = None, code=None) -> dict:
    """What renders the frames, as a JSON-able dict.

    Parameters
    ----------
    variant : str, optional
        The Mitsuba variant (default: the one :func:`simbench.backend.init`
        chooses on this machine).
    code : dict, optional
        The code that shapes the frames, as :data:`FRAME_CODE` (its default).

    Returns
    -------
    dict
        ``code`` (sha256 over the modules' code fingerprints, 16 hex digits),
        ``mitsuba``, ``drjit`` (installed versions), ``variant`` and ``meshes`` (the
        versions of :data:`MESH_LIBRARIES`).
    """
    if variant is None:
        from .backend import init
        variant = init()
    h = hashlib.sha256()
    for name, defs in (FRAME_CODE if code is None else code).items():
        h.update(f"{name}:{code_fingerprint(_module_source(name), defs)}\n".encode())
    return {"code": h.hexdigest()[:16], "mitsuba": _version("mitsuba"),
            "drjit": _version("drjit"), "variant": str(variant),
            "meshes": {lib: _version(lib) for lib in MESH_LIBRARIES}}


_PROCESS: dict = {}


def process_renderer() -> dict:
    """:func:`renderer_fingerprint` of this process, read once, at its first use.

    The code a process renders with is the code it imported, not what the
    files hold later: an edit while a long render runs must not relabel the
    frames. The render paths (the cache key, the manifest, each worker
    process) use this, and a worker whose code differs from its parent's is
    refused (:func:`simbench.render.render_dataset`).
    """
    if "renderer" not in _PROCESS:
        _PROCESS["renderer"] = renderer_fingerprint()
    return dict(_PROCESS["renderer"])


def dataset_key(scenario: dict, renderer: dict) -> str:
    """12 hex digits naming a dataset: its resolved scenario and its renderer."""
    from .dataset import scenario_sha256
    canon = json.dumps({"scenario": scenario_sha256(scenario), "renderer": renderer},
                       sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canon.encode()).hexdigest()[:12]
