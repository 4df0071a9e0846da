"""Single-thread set-up and report writing shared by the CPU benchmarks.

Import it first (before numpy, scipy, OpenCV): it pins the BLAS/OpenMP pools
and OpenCV to one thread, so the figures are single-core ones.
"""
import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
             "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS"):
    os.environ[_var] = "1"

import cv2  # noqa: E402

cv2.setNumThreads(1)


def write_report(out, name: str, lines) -> None:
    """Write ``lines`` as ``out/name`` (folders made) and say where."""
    from pathlib import Path
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / name).write_text("\n".join(lines) + "\n")
    print(f"\nwrote {out / name}")
