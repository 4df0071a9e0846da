"""An estimator with planted faults, for the regression tests: the stack estimator whose
estimates are shifted or blurred, or whose frames are perturbed in their last bits."""
import numpy as np

from estimators.stack import StackEstimator


class Shifted:
    """``estimators.stack.StackEstimator`` with faults planted in what it returns.

    dz : a bias added to every stage z (um); sigma_z, sigma_uv : Gaussian noise added to
    stage z (um) and to each image coordinate (px); frame_eps : every frame multiplied by
    (1 + frame_eps * N(0, 1)) per pixel before it is estimated (another CPU's last bits).
    The noise is seeded per reset, so that two runs with the same options agree.
    """

    def __init__(self, dz=0.0, sigma_z=0.0, sigma_uv=0.0, frame_eps=0.0):
        self.inner = StackEstimator()
        self.dz, self.sigma_z, self.sigma_uv, self.frame_eps = dz, sigma_z, sigma_uv, frame_eps
        self.rng = np.random.default_rng(0)

    def calibrate(self, run):
        return self.inner.calibrate(run)

    def reset(self, guess):
        self.rng = np.random.default_rng(0)
        return self.inner.reset(guess)

    def estimate(self, frame):
        if self.frame_eps:
            frame = frame * (1.0 + self.frame_eps * self.rng.standard_normal(frame.shape))
        e = self.inner.estimate(frame)
        e.stage_z = e.stage_z + self.dz + self.sigma_z * self.rng.standard_normal()
        e.uv = np.asarray(e.uv, float) + self.sigma_uv * self.rng.standard_normal(2)
        return e
