"""What several simulator tests build their platoons from: the gains, one BᵀP, the noise model,
and a start near the column's places (so that every law has work to do)."""

from __future__ import annotations

import math

import numpy as np

from cortege.control import gain_matrix
from cortege.signals.noise import UniformNoise

K_LEAD = gain_matrix([-4.0, -3.0])
K_FOLL = gain_matrix([-1.0, -2.5])
P = np.array([[1.2, 0.4], [0.4, 0.9]])
BTP = np.hstack((P[1, 0] * np.eye(2), P[1, 1] * np.eye(2)))  # BᵀP = [p21 I, p22 I]
LAYER = 0.05
#: zero-mean, symmetric sensor noise: |δ_p| ≤ 2 cm, |δ_v| ≤ 5 cm/s per axis
NOISE = UniformNoise([-0.02, -0.02, -0.05, -0.05], [0.02, 0.02, 0.05, 0.05])


def near_column(loop, batch: int, rng, speed_spread: float = 0.0) -> np.ndarray:
    """Every robot at its place in the loop's column at t = 0 (the reference's heading and speed),
    then moved by ~10 cm and ~0.2 rad (and the speed by ``speed_spread``), shape (batch, n, 4)."""
    n = loop.K.shape[0]
    pos, vel, _ = loop.reference.evaluate(0.0)
    d, _ = loop.offsets.evaluate(0.0)
    p = pos + np.vstack((np.zeros(2), np.cumsum(d, axis=0)))
    x0 = np.concatenate((np.broadcast_to(p, (batch, n, 2)), np.full((batch, n, 1), math.atan2(vel[1], vel[0])),
                         np.full((batch, n, 1), np.hypot(*vel))), axis=-1).copy()
    x0[..., :2] += 0.1 * rng.normal(size=(batch, n, 2))
    x0[..., 2] += 0.2 * rng.normal(size=(batch, n))
    if speed_spread:
        x0[..., 3] += speed_spread * rng.normal(size=(batch, n))
    return x0
