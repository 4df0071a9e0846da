"""Block-mean decimation shared by the image statistics of ``spin`` and ``symmetry_centre``."""
from __future__ import annotations

import cv2
import numpy as np

__all__ = ["block_mean"]


def block_mean(a, step: int, dtype=np.float32) -> np.ndarray:
    """Mean over step x step blocks of a 2-D array, as ``dtype``.

    The trailing rows and columns that do not fill a block are dropped. Unlike
    plain subsampling it does not alias a rim 2-3 px wide. Block (i, j) is
    centred on pixel ``(j * step + (step - 1) / 2, i * step + (step - 1) / 2)``
    of ``a``. ``step`` 1 returns ``a`` as ``dtype``.
    """
    if step == 1:
        return np.asarray(a, dtype)
    a = np.asarray(a, np.float32)
    h, w = a.shape[0] // step, a.shape[1] // step
    # INTER_AREA at an integer factor is the block mean
    out = cv2.resize(a[:h * step, :w * step], (w, h), interpolation=cv2.INTER_AREA)
    return out.astype(dtype, copy=False)
