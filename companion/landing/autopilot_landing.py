"""The landing flown by the autopilot's own precision landing (mission control: landing_target).

The companion does not fly: once the pad is confirmed below, it switches the autopilot to its
precision-landing mode (PX4 AUTO.PRECLAND, ArduPilot LAND with PLND) and streams LANDING_TARGET
from the pad estimate. The safety checker still decides: a blocked pad switches the autopilot
to HOLD, a clear one back to precision landing; a hold that times out aborts (never to LAND).
Any mode change the companion did not ask for ends its part at once.

    ACQUIRE -> CENTER_DESCEND (autopilot precision landing) -> LANDED
                  |    ^
                  v    |  (pad not clear / clear again)
               SAFETY_HOLD (autopilot HOLD) -> FALLBACK after the timeout
"""

from __future__ import annotations

import asyncio
import logging
import time

import numpy as np

from ..vehicle.landing_target import LandingTargetLink
from .phases import LandingResult, LandingStateMachine, Phase

log = logging.getLogger("companion.landing")

MODE_SETTLE_S = 1.0  # a commanded mode may take this long to show in the heartbeat


class AutopilotLandingMachine(LandingStateMachine):
    """Shares the state machine's helpers (announce, safety, results); its own phases' behaviour."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        cfg = self.m.landing_target
        self.target_link = LandingTargetLink(cfg.url, cfg.dialect, link=self.link)
        self.expected_mode: str | None = None
        self.expected_since = 0.0
        self.landing_mode = "PRECLAND" if cfg.dialect == "px4" else "LAND"
        self.RUNNERS = {Phase.ACQUIRE: self.run_state_acquire, Phase.CENTER_DESCEND: self.run_state_precision_land,
                        Phase.SAFETY_HOLD: self.run_state_target_hold}

    # ------------------------------------------------------------------ commands

    async def _command_mode(self, mode: str) -> bool:
        ok = await asyncio.to_thread(self.target_link.set_mode, mode)
        if ok:
            self.expected_mode, self.expected_since = mode, self.now()
        return ok

    def _foreign_mode(self) -> str | None:
        """A mode the companion did not ask for (a pilot, or the autopilot's own failsafe)."""
        mode = self.target_link.mode
        if self.expected_mode is None or self.now() - self.expected_since < MODE_SETTLE_S:
            return None
        return mode if mode != self.expected_mode else None

    def _stream_target(self) -> None:
        d = self.m.descent
        # In the last metre the pad leaves the view; it does not move, so the estimate goes on
        # being sent for blind_estimate_max_age_s: PX4's precland wants a target less than 0.5 s
        # old near the ground ("Lost landing target") and would otherwise land where it is.
        blind = self.height_above_pad() < d.blind_below_height_m
        est = self.fresh_estimate(d.blind_estimate_max_age_s if blind else d.max_estimate_age_s)
        now = time.monotonic()
        pose = self.link.history.pose_at(now)
        if est is None or pose is None:
            return  # no usable pad: say nothing (the autopilot's own timeout applies)
        # The landing's frame is the autopilot's smoothed (LinkConfig.position_smoothing_s); PX4
        # wants the target in its own local frame, so the pad goes where it is from the vehicle,
        # added to the autopilot's own position (a fixed offset between the frames on PX4 SITL
        # put the target 0.2-0.8 m off).
        t = self.link.telemetry
        autopilot = np.asarray(getattr(t, "autopilot_position_ned", t.position_ned), float)
        frame_offset = autopilot - np.asarray(t.position_ned, float)
        if not np.all(np.isfinite(frame_offset)) or self.m.landing_target.dialect != "px4":
            frame_offset = np.zeros(3)  # (ArduPilot's is relative to the vehicle: no frame to change)
        self.target_link.send_target(est.position_ned + frame_offset, est.heading, pose, now)

    # ------------------------------------------------------------------ switch_to_state_*

    async def switch_to_precision_land(self, reason: str) -> bool:
        if not await self._command_mode(self.landing_mode):
            await self.switch_to_fallback(f"autopilot refused {self.landing_mode}")
            return False
        self._enter(Phase.CENTER_DESCEND, f"{reason}; autopilot {self.landing_mode} on LANDING_TARGET "
                                          f"({self.m.landing_target.dialect})")
        return True

    async def switch_to_target_hold(self, reason: str) -> bool:
        self.holds += 1
        await self._command_mode("HOLD")
        self._enter(Phase.SAFETY_HOLD, reason, "warning")
        return True

    async def switch_to_fallback(self, reason: str, action: str | None = None) -> bool:
        action = action or self.m.fallback
        mode = {"land": "LAND", "hold": "HOLD", "rtl": "RTL"}[action]
        self._enter(Phase.FALLBACK, f"{reason}: {action}", "warning")
        self.reason = reason
        if not await self._command_mode(mode):
            log.error("fallback %s refused", mode)
        return True

    # ------------------------------------------------------------------ run_state_*

    async def run_state_acquire(self) -> None:
        if self._confirmed():
            await self.switch_to_precision_land(f"pad seen ({self.pipeline.detections} detections)")
            return
        if self._timed_out(self.m.acquisition.timeout_s):
            await self.switch_to_fallback(f"pad not found in {self.m.acquisition.timeout_s:.0f} s")

    async def run_state_precision_land(self) -> None:
        t = self.link.telemetry
        if t.landed_state == "ON_GROUND" or not t.armed:
            self._enter(Phase.LANDED, "touchdown detected by the autopilot")
            return
        verdict = self.safety.assess(self.now(), self.height_above_pad())
        if verdict.hold:
            await self.switch_to_target_hold(verdict.reason)
            return
        if self._timed_out(self.m.descent.timeout_s):
            await self.switch_to_fallback(f"precision landing not done in {self.m.descent.timeout_s:.0f} s")
            return
        self._stream_target()

    async def run_state_target_hold(self) -> None:
        s = self.m.safety
        verdict = self.safety.assess(self.now(), self.height_above_pad())
        self._stream_target()
        if verdict.clear:
            self.ctx.clear_since = self.ctx.clear_since or self.now()
            if self.now() - self.ctx.clear_since >= s.clear_for_s:
                await self.switch_to_precision_land(f"pad clear for {s.clear_for_s:.0f} s, resuming")
            return
        self.ctx.clear_since = None
        self.ctx.last_reason = verdict.reason
        if self._timed_out(s.hold_timeout_s):
            await self.abort_safety_hold()

    # ------------------------------------------------------------------ main loop

    async def run(self) -> LandingResult:
        self.started_t = self.now()
        await self.link.wait_ready()
        await asyncio.to_thread(self.target_link.open)
        try:
            await asyncio.to_thread(self.target_link.wait_heard)
            t = self.link.telemetry
            if not t.armed or t.landed_state == "ON_GROUND":
                self._enter(Phase.ABORTED, "vehicle is not flying: nothing to land", "error")
            else:
                self.ground_down_m = float(self.position()[2] + t.relative_altitude_m)
                self._enter(Phase.ACQUIRE, "looking for the pad below (autopilot precision landing)")
                await self.tick_loop(1.0 / self.m.landing_target.rate_hz)
        finally:
            self.target_link.close()
        return await self.result()

    async def guards(self) -> bool:
        foreign = self._foreign_mode()
        if foreign is not None:
            self._enter(Phase.PILOT_OVERRIDE, f"mode changed to {foreign}; companion stopped", "warning")
            self.reason = f"mode changed to {foreign}"
            return True
        return await self.stop_guard()

    def failure_is_the_control_loss(self) -> bool:
        return False  # the companion streams no setpoints here: a failure is a failure
