"""What produced a dataset's frames: the renderer's fingerprint and the cache key.

A cached dataset is reused only if it was rendered from the same resolved
scenario *by the same renderer*. The renderer is the code that shapes frames
(the Mitsuba scene, the telecentric sensor, the integrator, the PSF and the
camera model, the trajectories and the CAD) plus the Mitsuba and Dr.Jit
versions and the variant (``llvm_*`` and ``cuda_*`` frames differ in their
last bits). The code enters as a sha256 of each module's syntax tree with its
docstrings removed, so editing a comment or a docstring keeps the caches and
any change to the code itself renders anew. That errs on the safe side: a
refactor that keeps every frame bit for bit also re-renders.
"""
from __future__ import annotations

import ast
import hashlib
import importlib.metadata
import importlib.util
import json
from pathlib import Path

__all__ = ["FRAME_MODULES", "code_fingerprint", "renderer_fingerprint", "dataset_key"]

#: the modules whose code shapes a rendered frame or its ground truth
FRAME_MODULES = (
    "simbench.backend", "simbench.scene", "simbench.sensor", "simbench.integrator",
    "simbench.imaging", "simbench.render",
    "scenes.gear", "scenes.model", "scenes.camera", "scenes.geometry", "scenes.trajectory",
    "scenes.scenario",
)


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return tree


def code_fingerprint(source: str) -> str:
    """sha256 of Python ``source`` as code: comments, docstrings and layout left out."""
    tree = _strip_docstrings(ast.parse(source))
    return hashlib.sha256(ast.dump(tree, annotate_fields=False).encode()).hexdigest()


def _module_source(name: str) -> str:
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.origin:
        raise ImportError(f"module {name} (one of simbench.provenance.FRAME_MODULES) not found")
    return Path(spec.origin).read_text(encoding="utf-8")


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "absent"


def renderer_fingerprint(variant: str | None = None, modules=FRAME_MODULES) -> dict:
    """What renders the frames, as a JSON-able dict.

    Parameters
    ----------
    variant : str, optional
        The Mitsuba variant (default: the one :func:`simbench.backend.init`
        chooses on this machine).
    modules : sequence of str
        Modules whose code shapes the frames (default :data:`FRAME_MODULES`).

    Returns
    -------
    dict
        ``code`` (sha256 over the modules' code fingerprints, 16 hex digits),
        ``mitsuba``, ``drjit`` (installed versions) and ``variant``.
    """
    if variant is None:
        from .backend import init
        variant = init()
    h = hashlib.sha256()
    for name in modules:
        h.update(f"{name}:{code_fingerprint(_module_source(name))}\n".encode())
    return {"code": h.hexdigest()[:16], "mitsuba": _version("mitsuba"),
            "drjit": _version("drjit"), "variant": str(variant)}


def dataset_key(scenario: dict, renderer: dict) -> str:
    """12 hex digits naming a dataset: its resolved scenario and its renderer."""
    from .dataset import scenario_sha256
    canon = json.dumps({"scenario": scenario_sha256(scenario), "renderer": renderer},
                       sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canon.encode()).hexdigest()[:12]
