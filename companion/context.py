"""The landing's context, published by the state machine once per tick and read by perception
and safety (instead of callbacks into the state machine): data flows one way, from the state
machine out, and readers in other threads see one consistent snapshot."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LandingContext:
    t: float = 0.0
    phase: str = ""
    """The state machine's phase (its value, e.g. "center_descend"); "" before the landing starts."""
    pad_expected_ned: np.ndarray | None = None
    """Where the mission says the pad is, in the local frame (before any pad estimate)."""


class ContextBoard:
    """The latest LandingContext; publish() from the state machine, latest from anywhere."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._latest = LandingContext()

    def publish(self, context: LandingContext) -> None:
        with self._lock:
            self._latest = context

    @property
    def latest(self) -> LandingContext:
        with self._lock:
            return self._latest
