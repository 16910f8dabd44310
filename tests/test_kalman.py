"""companion/estimation/kalman.py gives filterpy's results to the last bit (it replaced filterpy,
whose package pulls matplotlib into the drone's install): the same random runs through both, in
every way the trackers and the target estimator use them."""

import numpy as np
import pytest

from companion.estimation.kalman import KalmanFilter, white_noise_acceleration

filterpy = pytest.importorskip("filterpy")
from filterpy.common import Q_discrete_white_noise  # noqa: E402
from filterpy.kalman import KalmanFilter as FilterpyKalmanFilter  # noqa: E402


def _random_spd(rng, n):
    a = rng.normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


@pytest.mark.parametrize("dim_x,dim_z", [(6, 4), (4, 2), (5, 3), (6, 3)])
@pytest.mark.parametrize("seed", range(5))
def test_same_bits_as_filterpy(dim_x, dim_z, seed):
    rng = np.random.default_rng(seed)
    ours, theirs = KalmanFilter(dim_x, dim_z), FilterpyKalmanFilter(dim_x=dim_x, dim_z=dim_z)
    x0, p0 = rng.normal(size=(dim_x, 1)), _random_spd(rng, dim_x)
    h = np.hstack([np.eye(dim_z), rng.normal(size=(dim_z, dim_x - dim_z))])
    for kf in (ours, theirs):
        kf.x, kf.P, kf.H, kf.R = x0.copy(), p0.copy(), h.copy(), _random_spd(np.random.default_rng(seed + 100), dim_z)
    for step in range(40):
        f = np.eye(dim_x) + rng.normal(scale=0.05, size=(dim_x, dim_x))
        q = _random_spd(rng, dim_x) * 1e-3
        if step % 3 == 0:  # the filter's own F and Q, set as attributes
            ours.F, ours.Q, theirs.F, theirs.Q = f, q, f.copy(), q.copy()
            ours.predict()
            theirs.predict()
        else:  # this call's F and Q
            ours.predict(F=f, Q=q)
            theirs.predict(F=f, Q=q)
        z = rng.normal(size=dim_z)
        shape = [(dim_z, 1), (dim_z,), (1, dim_z)][step % 3]
        if step % 4 == 0:  # this call's R
            r = _random_spd(rng, dim_z)
            ours.update(z.reshape(shape), R=r)
            theirs.update(z.reshape(shape), R=r)
        else:
            ours.update(z.reshape(shape))
            theirs.update(z.reshape(shape))
        assert np.array_equal(ours.x, theirs.x), step
        assert np.array_equal(ours.P, theirs.P), step


@pytest.mark.parametrize("block_size,order_by_dim", [(1, True), (3, False), (3, True), (2, False)])
@pytest.mark.parametrize("dt,var", [(0.033, 0.5), (0.1, 2.0), (1.3, 1e-3)])
def test_process_noise_as_filterpy(block_size, order_by_dim, dt, var):
    ours = white_noise_acceleration(dt, var, block_size=block_size, order_by_dim=order_by_dim)
    theirs = Q_discrete_white_noise(dim=2, dt=dt, var=var, block_size=block_size, order_by_dim=order_by_dim)
    assert np.array_equal(ours, theirs)


def test_defaults_as_filterpy():
    ours, theirs = KalmanFilter(5, 3), FilterpyKalmanFilter(dim_x=5, dim_z=3)
    for name in ("x", "P", "F", "Q", "H", "R"):
        assert np.array_equal(getattr(ours, name), getattr(theirs, name)), name
