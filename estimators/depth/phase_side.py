"""Which side of focus: the sign of the object's phase (ours, beyond the paper).

Sharpness is even in defocus: eq. (7) has a solution either side of each
feature's focus, and a window's sharpness cannot tell them apart. The
intensity of a phase object is *odd* in defocus: by the transport-of-
intensity equation the deviation from the background is ``-(dz / k) I0
laplacian(phi)``, so the phase map recovered from it
(:func:`estimators.pose.phase.phase_side`) has the sign of ``-dz``. Its sign
flips where the object passes through the plane the TIE sees it in, which
for a thick object need not be where any one feature's sharpness peaks; so
the flip is calibrated, on the same stage scan as the sharpness models:

- :func:`calibrate_phase_side` fits a step to the calibration frames' signs
  against stage z: the flip position and its polarity (+1: sign +1 below the
  flip, an object denser than its medium), with the misclassified frames
  counted;
- :meth:`PhaseSideCalibration.side_hint` turns one frame's sign into the
  common side of focus of a rigid body's features: for feature i the two
  solutions of eq. (7) are ``d = +-|d_i|`` (relative to its focus); with the
  flip at ``f_i`` in the same units, the stage is below the flip when ``d <
  f_i``. Where exactly one of the two solutions agrees with the sign, the
  feature votes for it; the majority of the votes is the hint, none when no
  feature is decided (both solutions on one side of the flip: near focus).

On the bench's calibration scan the sign is right on every frame more than
2 um from focus; the flip sits about 1.5 um of depth beyond the median
feature's focus (``results/benchmarks/contour.md``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenes.errors import ConfigError

__all__ = ["PhaseSideCalibration", "calibrate_phase_side", "calibrate_phase_side_from_frames"]


@dataclass
class PhaseSideCalibration:
    """Step model of the phase sign against stage z.

    Attributes
    ----------
    flip_stage : float
        Stage position (um) where the sign flips (midway between the
        calibration frames on either side).
    polarity : int
        Sign below the flip: +1 for an object denser than its medium.
    snr_min : float
        Frames whose phase snr is below it carry no sign, in calibration and
        tracking alike. On frames of pure noise the snr of
        :func:`estimators.pose.phase.phase_side` passes 3 on about 4 % of
        them (99th percentile 3.3-3.8, the largest 4.6 in 300, white or
        PSF-blurred noise); their sign is a coin toss, so at the default 3
        about 2 % of such frames decide wrongly.
    n_used : int
        Calibration frames with a usable sign.
    n_wrong : int
        Of those, how many the step misclassifies (near the flip: the
        plateau vanishes there).
    """

    flip_stage: float
    polarity: int
    snr_min: float
    n_used: int
    n_wrong: int

    def stage_below(self, sign: int, snr: float) -> bool | None:
        """True if the frame's sign says the stage is below the flip, None if unusable."""
        if sign == 0 or not np.isfinite(snr) or snr < self.snr_min:
            return None
        return bool(sign == self.polarity)

    def branch_hint(self, z1: float, z2: float, sign: int, snr: float) -> int | None:
        """The global method's branch (1: z <= z_s, 2: beyond) from one frame's sign.

        ``z1``, ``z2``: the stage positions of the frame's sharpness on the
        two branches (:meth:`GlobalDepthTracker.candidates`). The branch whose
        candidate lies on the side of the flip the sign says; None when the
        sign is unusable or both (or neither) candidates agree with it.
        """
        below = self.stage_below(sign, snr)
        if below is None or not (np.isfinite(z1) and np.isfinite(z2)):
            return None
        ok1, ok2 = (z1 < self.flip_stage) == below, (z2 < self.flip_stage) == below
        if ok1 == ok2:
            return None
        return 1 if ok1 else 2

    def side_hint(self, d: np.ndarray, flip: np.ndarray, sign: int, snr: float) -> int | None:
        """The rigid body's side of focus (+1 beyond, -1 nearer) from one frame's sign.

        Parameters
        ----------
        d : (F,) array
            Fresh depths relative to each feature's focus (either solution of
            eq. 7: only ``|d|`` is used); NaN for no estimate, 0 at the peak.
        flip : (F,) array
            The flip position relative to each feature's focus, in the units
            of ``d`` (``k flip_stage - b_i`` when ``d = k s - b_i``).
        sign, snr : int, float
            The frame's phase sign and its snr.

        Returns
        -------
        int or None
            +1 or -1 by the majority of the decided features; None if the
            sign is unusable or no feature is decided.
        """
        below = self.stage_below(sign, snr)
        if below is None:
            return None
        m = np.abs(np.asarray(d, float))
        f = np.asarray(flip, float)
        ok = np.isfinite(m) & np.isfinite(f) & (m > 0)
        if not ok.any():
            return None
        m, f = m[ok], f[ok]
        plus_agrees = (m < f) == below         # +|d| lies below the flip iff |d| < f
        minus_agrees = (-m < f) == below
        votes = np.where(plus_agrees & ~minus_agrees, 1, np.where(minus_agrees & ~plus_agrees, -1, 0))
        s = int(np.sign(votes.sum()))
        return s if s != 0 else None


def calibrate_phase_side(stage_z, signs, snr, snr_min: float = 3.0) -> PhaseSideCalibration:
    """Fit the step of the phase sign against stage z on a calibration scan.

    Parameters
    ----------
    stage_z : (K,) array
        Stage positions (um) of the calibration frames (any order, both
        passes of an up-and-down scan).
    signs : (K,) int array
        Phase sign per frame (+1, -1; 0 unmeasured).
    snr : (K,) array
        Phase snr per frame.
    snr_min : float
        Frames below it are left out (> 0).

    Returns
    -------
    PhaseSideCalibration

    Raises
    ------
    ConfigError
        Mismatched lengths, fewer than 4 usable frames, a sign that never
        changes over the scan, or a step that misclassifies more than a
        quarter of the frames (the sign does not follow the side of focus).
    """
    z = np.asarray(stage_z, float).ravel()
    s = np.asarray(signs).ravel().astype(int)
    q = np.asarray(snr, float).ravel()
    if not (z.size == s.size == q.size):
        raise ConfigError("signs", f"{s.size} signs, {q.size} snr for {z.size} stage positions",
                          "need one of each per calibration frame")
    if not (np.isfinite(snr_min) and snr_min > 0):
        raise ConfigError("snr_min", snr_min, "must be a finite number > 0")
    use = np.isfinite(z) & (s != 0) & np.isfinite(q) & (q >= snr_min)
    if use.sum() < 4:
        raise ConfigError("signs", f"{int(use.sum())} usable frames",
                          f"need >= 4 calibration frames with phase snr >= {snr_min:g}")
    z, s = z[use], s[use]
    if np.all(s == s[0]):
        raise ConfigError("signs", f"all {s.size} usable frames have sign {s[0]:+d}",
                          "the scan must cross the plane where the phase sign flips")
    order = np.argsort(z, kind="stable")
    zs, ss = z[order], s[order]
    cuts = np.r_[zs[0] - 1.0, 0.5 * (zs[1:] + zs[:-1]), zs[-1] + 1.0]
    best = None
    for pol in (1, -1):
        # wrong(c) = frames below c with sign != pol + frames above with sign != -pol
        below_wrong = np.r_[0, np.cumsum(ss != pol)]
        above_wrong = np.r_[np.cumsum((ss != -pol)[::-1])[::-1], 0]
        wrong = below_wrong + above_wrong
        i = int(np.argmin(wrong))
        # the middle of the run of equally good cuts
        j = i
        while j + 1 < wrong.size and wrong[j + 1] == wrong[i]:
            j += 1
        cand = (int(wrong[i]), pol, 0.5 * (cuts[i] + cuts[j]))
        if best is None or cand[0] < best[0]:
            best = cand
    n_wrong, pol, flip = best
    if n_wrong > 0.25 * zs.size:
        raise ConfigError("signs", f"{n_wrong} of {zs.size} frames off the best step",
                          "the phase sign does not follow the side of focus on this scan")
    return PhaseSideCalibration(flip_stage=float(flip), polarity=int(pol), snr_min=float(snr_min),
                                n_used=int(zs.size), n_wrong=int(n_wrong))


def calibrate_phase_side_from_frames(frames, stage_z, mask, snr_min: float = 3.0):
    """The phase sign of every frame of a scan inside the object's footprint ``mask``
    (:func:`estimators.pose.phase.phase_side`) and the step fitted to it.

    Returns (calibration or None, signs (K,) int, snr (K,), error): where the
    scan does not support the cue the calibration is None and ``error`` says
    why (the :class:`ConfigError` of :func:`calibrate_phase_side`), else "".
    """
    from estimators.pose.phase import phase_side
    sides = np.array([phase_side(f, mask) for f in frames], dtype=float).reshape(-1, 2)
    signs, snr = sides[:, 0].astype(int), sides[:, 1]
    try:
        return calibrate_phase_side(stage_z, signs, snr, snr_min=snr_min), signs, snr, ""
    except ConfigError as exc:
        return None, signs, snr, str(exc)
