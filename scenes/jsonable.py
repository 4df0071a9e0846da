"""Plain JSON values from numpy-laden structures (the bottom layer: scenes,
estimators and simbench all write JSON)."""
from __future__ import annotations

import math

import numpy as np

__all__ = ["jsonable"]


def jsonable(x):
    """Plain Python types: dicts (str keys), lists, bool, int, float; NaN/inf as None
    (strict JSON has no NaN); numpy scalars and arrays converted; anything else as is."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    return x
