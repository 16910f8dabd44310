"""The linear Kalman filter the trackers and the target estimator share.

The textbook filter with column-vector state, the Joseph form of the covariance update, and the
piecewise white-noise acceleration model for the process noise. It replaces filterpy, which the
daemon used for exactly this and whose package declares matplotlib as a dependency (the drone's
base install needs no plotting). The operations and their order are filterpy's, so the results
are the same to the last bit: tests/test_kalman.py runs both side by side where filterpy is
installed (the test extra).
"""

from __future__ import annotations

import numpy as np


class KalmanFilter:
    """x: state (dim_x, 1); P: its covariance; F: transition; Q: process noise; H: measurement
    matrix (dim_z, dim_x); R: measurement noise. All start as filterpy's do: x zero, P, F, Q, R
    identity, H zero."""

    def __init__(self, dim_x: int, dim_z: int) -> None:
        self.dim_x, self.dim_z = dim_x, dim_z
        self.x = np.zeros((dim_x, 1))
        self.P = np.eye(dim_x)
        self.F = np.eye(dim_x)
        self.Q = np.eye(dim_x)
        self.H = np.zeros((dim_z, dim_x))
        self.R = np.eye(dim_z)
        self._I = np.eye(dim_x)

    def predict(self, F: np.ndarray | None = None, Q: np.ndarray | float | None = None) -> None:
        """x = F x, P = F P F' + Q (this call's F and Q, else the filter's)."""
        if F is None:
            F = self.F
        if Q is None:
            Q = self.Q
        elif np.isscalar(Q):
            Q = np.eye(self.dim_x) * Q
        self.x = np.dot(F, self.x)
        self.P = np.dot(np.dot(F, self.P), F.T) + Q

    def update(self, z, R: np.ndarray | float | None = None) -> None:
        """Fuse the measurement z (dim_z values, any shape), with this call's R or the filter's."""
        if z is None:
            return
        if R is None:
            R = self.R
        elif np.isscalar(R):
            R = np.eye(self.dim_z) * R
        z = _column(z, self.dim_z)
        H = self.H
        y = z - np.dot(H, self.x)
        PHT = np.dot(self.P, H.T)
        S = np.dot(H, PHT) + R
        K = np.dot(PHT, np.linalg.inv(S))
        self.x = self.x + np.dot(K, y)
        I_KH = self._I - np.dot(K, H)
        self.P = np.dot(np.dot(I_KH, self.P), I_KH.T) + np.dot(np.dot(K, R), K.T)


def _column(z, dim_z: int) -> np.ndarray:
    z = np.atleast_2d(z)
    if z.shape[1] == dim_z:
        z = z.T
    if z.shape != (dim_z, 1):
        raise ValueError(f"a measurement of {dim_z} values is needed, got shape {z.shape}")
    return z


def white_noise_acceleration(dt: float, var: float, block_size: int = 1, order_by_dim: bool = True) -> np.ndarray:
    """Process noise of a constant-velocity model driven by white acceleration noise of variance
    var, held over each step of dt: [[dt^4/4, dt^3/2], [dt^3/2, dt^2]] * var per axis. For
    block_size axes, ordered by axis ([x, vx, y, vy, ...], order_by_dim) or by derivative
    ([x, y, ..., vx, vy, ...])."""
    q = np.array([[.25 * dt**4, .5 * dt**3], [.5 * dt**3, dt**2]])
    if block_size == 1:
        return q * var
    out = np.zeros((2 * block_size, 2 * block_size))
    for k in range(block_size):
        for i in range(2):
            for j in range(2):
                if order_by_dim:
                    out[2 * k + i, 2 * k + j] = q[i, j]
                else:
                    out[i * block_size + k, j * block_size + k] = q[i, j]
    return out * var
