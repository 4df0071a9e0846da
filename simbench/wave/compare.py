"""How far two engines' frames of the same scan are apart: pure functions on stacks.

Used by ``tools/wave_crosscheck.py`` on the ray renderer's and the wave
model's frames of one calibration scan; each returns plain numbers.

- :func:`plane_correlation`: Pearson correlation of two images, plane by plane.
- :func:`focus_curves`: a focus measure over every frame of a stack.
- :func:`spearman`: rank correlation of two curves.
- :func:`peak_position`: the sub-step position of a curve's largest value.
- :func:`radial_profile`: the mean intensity on circles about a centre.
- :func:`bright_side`: on which side of a circular edge a profile's bright
  line lies (Becke's rule).
"""
from __future__ import annotations

import numpy as np

from scenes.errors import ConfigError

__all__ = ["plane_correlation", "focus_curves", "spearman", "peak_position", "radial_profile",
           "bright_side"]


def plane_correlation(a, b, region=None) -> np.ndarray:
    """(N,) Pearson correlation of planes a[i] and b[i] (over ``region`` = (r0, r1, c0, c1))."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or a.ndim != 3:
        raise ConfigError("stacks", (a.shape, b.shape), "must be two (N, H, W) stacks of one shape")
    if region is not None:
        r0, r1, c0, c1 = region
        a, b = a[:, r0:r1, c0:c1], b[:, r0:r1, c0:c1]
    a = a.reshape(len(a), -1) - a.reshape(len(a), -1).mean(1, keepdims=True)
    b = b.reshape(len(b), -1) - b.reshape(len(b), -1).mean(1, keepdims=True)
    return (a * b).sum(1) / np.sqrt((a * a).sum(1) * (b * b).sum(1))


def focus_curves(frames, codes=("GDER", "GLVN"), region=None) -> dict:
    """{code: (N,) focus values of each frame} (:func:`estimators.focus.measure_frames`)."""
    from estimators.focus import measure_frames
    return {c: measure_frames(c, np.asarray(frames, float), region) for c in codes}


def spearman(a, b) -> float:
    """Spearman's rank correlation of two equal-length curves (ties by mean rank)."""
    from scipy.stats import spearmanr
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or a.ndim != 1 or len(a) < 3:
        raise ConfigError("curves", (a.shape, b.shape), "must be two 1-D curves of one length >= 3")
    return float(spearmanr(a, b).statistic)


def peak_position(z, curve) -> float:
    """The z of a curve's maximum: the parabola through the largest sample and its two
    neighbours (the sample itself at either end of the curve)."""
    z, c = np.asarray(z, float), np.asarray(curve, float)
    i = int(np.argmax(c))
    if i == 0 or i == len(c) - 1:
        return float(z[i])
    p = np.polyfit(z[i - 1:i + 2], c[i - 1:i + 2], 2)
    return float(-p[1] / (2 * p[0])) if p[0] < 0 else float(z[i])


def radial_profile(image, centre_px, radii_px) -> np.ndarray:
    """Mean of ``image`` on each circle of radius ``radii_px`` about ``centre_px`` = (u, v),
    bilinear samples every half pixel of arc."""
    from scipy.ndimage import map_coordinates
    img = np.asarray(image, float)
    out = []
    for r in np.asarray(radii_px, float):
        n = max(16, int(np.ceil(4 * np.pi * r)))
        a = 2 * np.pi * np.arange(n) / n
        out.append(map_coordinates(img, [centre_px[1] + r * np.sin(a), centre_px[0] + r * np.cos(a)],
                                   order=1, mode="nearest").mean())
    return np.asarray(out)


def bright_side(radii, profile, edge) -> str:
    """``"inside"`` (r < edge) or ``"outside"``: where a profile across a circular edge has
    its brightest point."""
    r = np.asarray(radii, float)
    return "inside" if r[int(np.argmax(profile))] < edge else "outside"
