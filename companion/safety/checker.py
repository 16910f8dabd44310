"""The safety-checker interface the landing phases ask, and the simple checkers.

The obstacle-aware checker (detections, tracks, occlusion, traffic) implements the same
interface; the phases never look at obstacles themselves.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True)
class SafetyVerdict:
    """clear: the descent may go on. hold: go into the safety hold now (by default, whenever
    not clear); a verdict that is neither (no recent evidence yet) pauses the descent."""

    clear: bool
    reason: str = ""
    blocked: bool | None = None
    cause: str = ""  # obstacle, predicted, occlusion, no_evidence, traffic, scripted

    @property
    def hold(self) -> bool:
        return (not self.clear) if self.blocked is None else self.blocked


CLEAR = SafetyVerdict(True)


class SafetyChecker(Protocol):
    def assess(self, now: float, height_above_pad_m: float | None) -> SafetyVerdict: ...


class AlwaysClear:
    """No obstacle sensing configured: the pad is assumed clear."""

    def assess(self, now: float, height_above_pad_m: float | None) -> SafetyVerdict:
        return CLEAR
