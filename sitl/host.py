"""The simulated hardware split over this machine's cores, and a watch on the host itself.

On a real drone the autopilot is a board of its own; here the fake autopilot and the camera
get one core and the companion the other, so neither slows the other down. The CI machines are
virtual machines whose host sometimes freezes a virtual core for 50-200 ms; a small watcher
pinned to the companion's core logs those freezes, so that a test can tell a late setpoint
caused by the host from one caused by the companion.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time

WATCH_PERIOD_S = 0.002
FREEZE_S = 0.012  # a wake-up this much later than asked is a freeze
MAX_FREEZES = 4096


def _cores() -> list[int]:
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return []


def split_cores() -> tuple[set[int] | None, set[int] | None]:
    """(companion cores, simulator cores), or (None, None) where there is only one core."""
    cores = _cores()
    if len(cores) < 2:
        return None, None
    return {cores[0]}, set(cores[1:])


def pin(pid: int, cores: set[int] | None) -> None:
    if cores:
        try:
            os.sched_setaffinity(pid, cores)
        except OSError:
            pass


def _watch(cores, freezes, count, stop) -> None:
    pin(0, cores)
    last = time.monotonic()
    while not stop.is_set():
        time.sleep(WATCH_PERIOD_S)
        now = time.monotonic()
        late = now - last - WATCH_PERIOD_S
        if late > FREEZE_S:
            with count.get_lock():
                i = int(count.value)
                if i < MAX_FREEZES:
                    freezes[2 * i], freezes[2 * i + 1] = now - late, now
                    count.value = i + 1
        last = now


class FreezeWatch:
    """A process that sleeps in short steps on the given cores and logs when it woke late."""

    def __init__(self, cores: set[int] | None):
        ctx = mp.get_context("spawn")
        self._freezes = ctx.Array("d", 2 * MAX_FREEZES, lock=False)
        self._count = ctx.Value("i", 0)
        self._stop = ctx.Event()
        self._proc = ctx.Process(target=_watch, args=(cores, self._freezes, self._count, self._stop),
                                 daemon=True, name="freeze-watch")

    def start(self) -> FreezeWatch:
        self._proc.start()
        return self

    def stop(self) -> list[tuple[float, float]]:
        self._stop.set()
        self._proc.join(timeout=2.0)
        if self._proc.is_alive():
            self._proc.kill()
        n = int(self._count.value)
        return [(self._freezes[2 * i], self._freezes[2 * i + 1]) for i in range(n)]
