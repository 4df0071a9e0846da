"""Mitsuba/Dr.Jit set-up: find a suitable libLLVM, choose the variant.

Dr.Jit's LLVM backend (the CPU variants ``llvm_ad_*``) needs libLLVM 16 or
newer: LLVM 15 aborts every kernel ("Cannot select: fmaximum") and 14 is
refused. :func:`init` looks for one, sets ``DRJIT_LIBLLVM_PATH`` *before*
``drjit`` is imported, and picks ``cuda_ad_*`` where a CUDA GPU is present.

Call :func:`init` (or :func:`mitsuba`) before anything else touches Mitsuba.
"""
from __future__ import annotations

import glob
import os
import re
import sys

__all__ = ["BackendError", "find_libllvm", "init", "mitsuba", "variant"]

MIN_LLVM = 16
_STATE: dict = {}

INSTALL_HINT = ("install libLLVM 16 or newer, e.g. `apt-get install -y libllvm19` on Debian/Ubuntu, "
                "or point DRJIT_LIBLLVM_PATH at such a libLLVM.so")


class BackendError(RuntimeError):
    """No usable Mitsuba backend (no GPU and no libLLVM >= 16)."""


def _llvm_version(path: str) -> int | None:
    name = os.path.basename(os.path.realpath(path))
    for pat in (r"libLLVM-(\d+)", r"libLLVM\.so\.(\d+)", r"libLLVM-(\d+)\.so"):
        m = re.search(pat, name)
        if m:
            return int(m.group(1))
    m = re.search(r"libLLVM-(\d+)", os.path.basename(path))
    if m:
        return int(m.group(1))
    m = re.search(r"llvm-(\d+)", path)
    return int(m.group(1)) if m else None


def _candidates() -> list[str]:
    pats = [
        "/usr/lib/x86_64-linux-gnu/libLLVM*.so*", "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
        "/usr/lib/llvm-*/lib/libLLVM*.so*", "/usr/lib64/libLLVM*.so*", "/usr/lib/libLLVM*.so*",
        "/usr/local/lib/libLLVM*.so*", "/opt/homebrew/opt/llvm/lib/libLLVM.dylib",
        "/usr/local/opt/llvm/lib/libLLVM.dylib",
    ]
    prefix = sys.prefix
    pats.append(os.path.join(prefix, "lib", "libLLVM*.so*"))
    out = []
    for p in pats:
        out.extend(glob.glob(p))
    return sorted(set(out))


def find_libllvm() -> tuple[str, int]:
    """Path and major version of the newest libLLVM >= 16 on this machine.

    ``DRJIT_LIBLLVM_PATH``, if set, is checked and used as is. Raises
    :class:`BackendError` saying what to install when none is found.
    """
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        if not os.path.isfile(env):
            raise BackendError(f"DRJIT_LIBLLVM_PATH = {env!r}: no such file; {INSTALL_HINT}")
        v = _llvm_version(env)
        if v is not None and v < MIN_LLVM:
            raise BackendError(f"DRJIT_LIBLLVM_PATH = {env!r} is LLVM {v}; Dr.Jit needs >= {MIN_LLVM}: "
                               f"{INSTALL_HINT}")
        return env, v or -1
    found = [(v, p) for p in _candidates() if (v := _llvm_version(p)) is not None]
    good = sorted(((v, p) for v, p in found if v >= MIN_LLVM), reverse=True)
    if not good:
        seen = ", ".join(f"LLVM {v} ({p})" for v, p in sorted(found)) or "none"
        raise BackendError(f"no libLLVM >= {MIN_LLVM} found for Dr.Jit's CPU backend (found: {seen}); "
                           f"{INSTALL_HINT}")
    return good[0][1], good[0][0]


def _has_cuda() -> bool:
    if os.environ.get("SIMBENCH_NO_CUDA"):
        return False
    for lib in ("libcuda.so.1", "libcuda.so"):
        for d in ("/usr/lib/x86_64-linux-gnu", "/usr/lib64", "/usr/local/cuda/lib64",
                  "/usr/lib/wsl/lib", "/usr/lib"):
            if os.path.exists(os.path.join(d, lib)):
                return os.path.exists("/dev/nvidiactl") or os.path.exists("/dev/dxg")
    return False


def init(spectral: str = "mono", prefer: str | None = None) -> str:
    """Import Mitsuba with a working variant and return its name.

    Parameters
    ----------
    spectral : {"mono", "rgb"}
        Colour mode of the variant.
    prefer : {"cuda", "llvm"} or None
        Force a backend; ``None`` (or env ``SIMBENCH_BACKEND``) picks
        ``cuda`` when a GPU is present, else ``llvm``.
    """
    if "variant" in _STATE:
        return _STATE["variant"]
    if spectral not in ("mono", "rgb"):
        raise BackendError(f"spectral = {spectral!r}: must be 'mono' or 'rgb'")
    prefer = prefer or os.environ.get("SIMBENCH_BACKEND") or ("cuda" if _has_cuda() else "llvm")
    if prefer not in ("cuda", "llvm"):
        raise BackendError(f"SIMBENCH_BACKEND = {prefer!r}: must be 'cuda' or 'llvm'")
    if prefer == "llvm" and "drjit" not in sys.modules:
        path, _ = find_libllvm()
        os.environ["DRJIT_LIBLLVM_PATH"] = path
    import mitsuba as mi
    variant = f"{prefer}_ad_{spectral}"
    try:
        mi.set_variant(variant)
    except Exception as exc:
        if prefer == "cuda":  # GPU driver present but unusable: fall back to the CPU
            path, _ = find_libllvm()
            os.environ.setdefault("DRJIT_LIBLLVM_PATH", path)
            variant = f"llvm_ad_{spectral}"
            mi.set_variant(variant)
        else:
            raise BackendError(f"cannot start Mitsuba variant {variant}: {exc}; {INSTALL_HINT}") from exc
    _STATE["variant"] = variant
    return variant


def mitsuba(spectral: str = "mono"):
    """The ``mitsuba`` module, initialised by :func:`init`."""
    init(spectral)
    import mitsuba as mi
    return mi


def variant() -> str | None:
    """The variant chosen by :func:`init`, or None before it ran."""
    return _STATE.get("variant")
