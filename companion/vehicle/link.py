"""The vehicle link: what the landing needs of an autopilot, whatever carries it. MavsdkLink
(MAVSDK, PX4 offboard) is the one implementation; the tests' doubles are others.

In the spirit of ArduPilot's AC_PrecLand backends: one small interface per kind of thing the
landing talks to (this one; PadDetector in perception/pad.py; ObstacleDetector in
perception/onnx_models.py; LandingTrigger in landing/triggers.py; SafetyChecker in
safety/checker.py)."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from ..control.centering import VelocitySetpoint
from ..estimation.vehicle_state import StateHistory


@runtime_checkable
class VehicleLink(Protocol):
    url: str
    telemetry: object
    """Latest values with their receive times (mavsdk_link.Telemetry's fields)."""
    history: StateHistory
    """The vehicle's recent poses, for applying each frame with the pose at its capture time."""
    control_loss: object | None
    """Set once the pilot or the autopilot has taken the vehicle out of the companion's hands."""
    outage_ended_t: float
    """When the autopilot was last heard again after a silence (time.monotonic(); -inf: never)."""

    async def wait_ready(self, timeout_s: float = 10.0) -> None: ...

    async def start_offboard(self, first: VelocitySetpoint) -> None: ...

    async def send(self, sp: VelocitySetpoint) -> bool:
        """One velocity setpoint; False (and nothing sent) once control is lost."""
        ...

    async def hand_over(self, mode: str) -> None:
        """Give the vehicle a defined behaviour (HOLD, LAND, RETURN_TO_LAUNCH) and stop streaming."""
        ...

    async def release(self) -> None: ...

    async def disarm(self) -> None: ...

    async def status_text(self, text: str, severity: str = "info") -> None: ...

    def rangefinder(self) -> tuple[float, float] | None: ...

    def resume_after_failsafe(self) -> None: ...

    def heard_status_since(self, t0: float) -> bool: ...
