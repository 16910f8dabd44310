"""How fast the autopilot's horizontal velocity loop follows the setpoints, identified in flight.

The gust observer (control/gust.py) models that loop as first order: a setpoint change is not a
push only if the model moves as the autopilot does. The loop's speed is the airframe's and the
autopilot's tuning: our fake autopilot follows in ~0.35 s, PX4 v1.16 SIH in ~0.9 s (fitted on
its flights, sitl/px4), a heavy vehicle on soft gains slower still. A model twice too fast takes
every setpoint change the slow loop has not followed yet for a push against it, and commands
more: on PX4 SIH that made the vehicle swing 10-30 cm about the pad. So the time constant is
fitted from what the companion sends and what the autopilot reports (its own velocity, which its
loop holds to the setpoint): over the last few seconds, the first-order response that best
matches the reported velocity, from a grid of time constants.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

SAMPLE_PERIOD_S = 0.05  # the window is resampled at this
WINDOW_S = 8.0  # fitted over this much of the latest history
REFIT_PERIOD_S = 1.0
MIN_EXCITATION_M_S = 0.08  # rms of the setpoint over the window: less says nothing of the loop
MIN_FITS = 3  # fits agreeing before the identified value is used
FITS_KEPT = 7  # the value used is the median of the latest fits
# Of the reported velocity's variance about the model that the best fit must explain: a window
# in which the vehicle did not follow its setpoints (a pilot, a limit, the ground) fits nothing.
MIN_EXPLAINED = 0.5
MAX_GAP_S = 0.3  # a longer silence between samples starts the history afresh


class VelocityLoopIdentifier:
    def __init__(self, prior_s: float, low_s: float = 0.15, high_s: float = 2.0):
        self.prior_s = prior_s
        self.grid_s = np.geomspace(low_s, high_s, 25)
        self._samples: deque[tuple[float, float, float, float, float]] = deque()
        self._fits: deque[float] = deque(maxlen=FITS_KEPT)
        self._last_fit_t = -math.inf

    @property
    def identified(self) -> bool:
        return len(self._fits) >= MIN_FITS

    @property
    def time_constant_s(self) -> float:
        """The identified time constant, or the prior until it is identified."""
        return float(np.median(self._fits)) if self.identified else self.prior_s

    def add(self, t: float, setpoint_ne, velocity_ne) -> None:
        """One setpoint sent at time t and the autopilot's horizontal velocity then (NED, m/s)."""
        sp, v = np.asarray(setpoint_ne, float)[:2], np.asarray(velocity_ne, float)[:2]
        if not (np.all(np.isfinite(sp)) and np.all(np.isfinite(v))):
            return
        s = self._samples
        if s and (t <= s[-1][0] or t - s[-1][0] > MAX_GAP_S):
            if t <= s[-1][0]:
                return
            s.clear()
        s.append((t, sp[0], sp[1], v[0], v[1]))
        while t - s[0][0] > WINDOW_S:
            s.popleft()
        if t - self._last_fit_t >= REFIT_PERIOD_S and t - s[0][0] >= 0.75 * WINDOW_S:
            self._last_fit_t = t
            fit = self._fit()
            if fit is not None:
                self._fits.append(fit)

    def _fit(self) -> float | None:
        a = np.array(self._samples)
        tt = np.arange(a[0, 0], a[-1, 0], SAMPLE_PERIOD_S)
        sp = np.column_stack([np.interp(tt, a[:, 0], a[:, k]) for k in (1, 2)])
        v = np.column_stack([np.interp(tt, a[:, 0], a[:, k]) for k in (3, 4)])
        if float(np.sqrt(np.mean((sp - sp.mean(axis=0)) ** 2))) < MIN_EXCITATION_M_S:
            return None
        # Every time constant at once: (grid, axes), the setpoint held over each sample period.
        k = (1.0 - np.exp(-SAMPLE_PERIOD_S / self.grid_s))[:, None]
        model = np.repeat(v[:1], len(self.grid_s), axis=0)
        sq = np.zeros(len(self.grid_s))
        for i in range(1, len(tt)):
            model += k * (sp[i - 1] - model)
            sq += ((v[i] - model) ** 2).sum(axis=1)
        costs = sq / (2 * (len(tt) - 1))
        best = int(np.argmin(costs))
        spread = float(np.mean((v - v.mean(axis=0)) ** 2))
        if best in (0, len(costs) - 1) or spread <= 0 or costs[best] > (1.0 - MIN_EXPLAINED) * spread:
            return None
        return float(self.grid_s[best])
