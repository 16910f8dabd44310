"""The vehicle link over MAVSDK 4.x: telemetry in, offboard velocity setpoints and commands out.

This is the only module that knows MAVSDK. It enforces the first safety rule itself: once the
pilot or the autopilot takes the vehicle out of OFFBOARD, the link stops streaming at once
(a zero setpoint, then the offboard plugin is torn down so MAVSDK's 20 Hz re-send ends) and
refuses further setpoints. It never answers a foreign mode change with a mode command.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import re
import time
from dataclasses import dataclass, field

from mavsdk import logging as mavsdk_logging
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.server_utility import ServerUtilityAsync, StatusTextType
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

from ..config import LinkConfig
from ..control.centering import VelocitySetpoint
from ..errors import LinkError
from ..estimation.vehicle_state import AutopilotVelocityError, SmoothedPosition, StateHistory

log = logging.getLogger(__name__)

MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAVLINK_MSG_ID_HEARTBEAT = 0
MAVLINK_MSG_ID_CURRENT_MODE = 436
MAV_AUTOPILOT_PX4 = 12
# PX4 custom modes (main, sub) by MAVSDK's FlightMode names; CURRENT_MODE carries them. PX4's
# PRECLAND has no FlightMode name: it reads as UNKNOWN, as MAVSDK's telemetry says.
PX4_MODE_NAMES = {
    (1, 0): "MANUAL", (2, 0): "ALTCTL", (3, 0): "POSCTL", (4, 1): "READY", (4, 2): "TAKEOFF", (4, 3): "HOLD",
    (4, 4): "MISSION", (4, 5): "RETURN_TO_LAUNCH", (4, 6): "LAND", (4, 8): "FOLLOW_ME", (5, 0): "ACRO",
    (6, 0): "OFFBOARD", (7, 0): "STABILIZED",
}
OFFBOARD_CONFIRM_TIMEOUT_S = 2.0
STATUSTEXT_MAX_CHARS = 50
# PX4's offboard-loss failsafe actions (COM_OBL_RC_ACT). A switch to one of them is the failsafe only
# with the autopilot's own word for it: HEARTBEAT system_status CRITICAL / EMERGENCY (PX4 sets it
# while vehicle_status.failsafe is on, until another mode is chosen) or its "Failsafe ..." STATUSTEXT
# within FAILSAFE_TEXT_WINDOW_S. The mode alone cannot tell a pilot's HOLD from the failsafe's.
FAILSAFE_MODES = {"HOLD", "LAND"}
FAILSAFE_STATES = {5, 6}  # MAV_STATE_CRITICAL, MAV_STATE_EMERGENCY
FAILSAFE_TEXT_WINDOW_S = 3.0
FAILSAFE_STATUS_SKEW_S = 0.5  # a heartbeat this much older than the mode change still carries its status
FAILSAFE_TEXT = re.compile(r"failsafe(?!.*\b(deactivated|cleared|off)\b)", re.IGNORECASE)
OUTAGE_S = 0.5
SEVERITY = {
    "info": StatusTextType.INFO, "notice": StatusTextType.NOTICE, "warning": StatusTextType.WARNING,
    "error": StatusTextType.ERROR, "critical": StatusTextType.CRITICAL,
}


class Offboard(OffboardAsync):
    """MAVSDK's offboard plugin, with the one call the teardown makes outside the event loop."""

    def set_velocity_ned_now(self, velocity: VelocityNedYaw) -> None:
        """Sent at once from the calling thread (the synchronous C call the async one wraps)."""
        self._plugin.set_velocity_ned(velocity)


_mavsdk_log = logging.getLogger("mavsdk")


def _route_mavsdk_logs(level, message, file, line) -> bool:
    # MAVSDK's C++ core prints to stdout by default; send it through Python logging instead.
    py_level = logging.WARNING if level >= mavsdk_logging.LogLevel.WARN else logging.DEBUG
    _mavsdk_log.log(py_level, "%s", message)
    return True


mavsdk_logging.log_subscribe(_route_mavsdk_logs)


@dataclass
class Telemetry:
    """Latest values, each with its receive time (monotonic s)."""

    flight_mode: str = "UNKNOWN"
    armed: bool = False
    landed_state: str = "UNKNOWN"
    latitude_deg: float = math.nan
    longitude_deg: float = math.nan
    relative_altitude_m: float = math.nan
    absolute_altitude_m: float = math.nan
    global_t: float = -math.inf
    position_ned: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    """The landing's position: the autopilot's, smoothed (LinkConfig.position_smoothing_s)."""
    autopilot_position_ned: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    velocity_ned: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    """The autopilot's velocity estimate: what its velocity loop holds the setpoint against."""
    velocity_error_ned: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    """How far off velocity_ned is, by the slope of the autopilot's own position over the last
    half second (PX4 SIH: 0.1-0.3 m/s for seconds). The vehicle really moves at velocity_ned less
    this."""
    local_t: float = -math.inf
    yaw: float = math.nan
    attitude_t: float = -math.inf
    rangefinder_m: float = math.nan
    rangefinder_max_m: float = math.nan
    rangefinder_t: float = -math.inf
    connected: bool = False
    mode_t: float = -math.inf
    armed_t: float = -math.inf
    landed_t: float = -math.inf
    system_status: int = 0
    """HEARTBEAT system_status (MAV_STATE) of the autopilot, and when it was last heard."""
    heartbeat_t: float = -math.inf


@dataclass
class ControlLoss:
    t: float
    mode: str
    why: str = field(default="")
    # The autopilot's offboard-loss failsafe (HOLD or LAND), confirmed by its status or STATUSTEXT:
    # the mission may resume after it; a pilot's mode is never resumed over.
    failsafe: bool = False


class MavsdkLink:
    def __init__(self, url: str, cfg: LinkConfig):
        self.url = url
        self.cfg = cfg
        self.telemetry = Telemetry()
        self.history = StateHistory()
        self.control_loss: ControlLoss | None = None
        self._mavsdk: Mavsdk | None = None
        self._system = None
        self._tasks: list[asyncio.Task] = []
        self._gens: list = []
        self._offboard: OffboardAsync | None = None
        self._in_control = False
        self._offboard_seen = False
        self._expected_modes: set[str] = set()
        self.setpoints_sent = 0
        self.last_heard_t = time.monotonic()
        self.outage_ended_t = -math.inf
        self.failsafe_text_t = -math.inf
        self._px4 = False  # CURRENT_MODE is read as PX4's custom modes only
        self._smoothing = SmoothedPosition(cfg.position_smoothing_s) if cfg.position_smoothing_s > 0 else None
        self._velocity_error = AutopilotVelocityError()
        self._heard_any = False

    # ------------------------------------------------------------------ connection

    async def connect(self) -> None:
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
        try:
            await self._mavsdk.add_any_connection(self.url)
        except Exception as exc:
            raise LinkError(f"cannot open MAVLink connection '{self.url}': {exc}") from None
        self._system = await self._mavsdk.first_autopilot(timeout_s=self.cfg.connect_timeout_s)
        if self._system is None:
            raise LinkError(f"no autopilot heard on '{self.url}' within {self.cfg.connect_timeout_s:.0f} s")
        self.last_heard_t = time.monotonic()  # connecting took a while: that was no outage
        self._telemetry = TelemetryAsync(self._system)
        self._action = ActionAsync(self._system)
        self._status = ServerUtilityAsync(self._system)
        self._direct = MavlinkDirectAsync(self._system)
        self.telemetry.connected = True
        self._watch(self._telemetry.subscribe_flight_mode(), self._on_mode)
        self._watch(self._telemetry.subscribe_armed(), self._on_armed)
        self._watch(self._telemetry.subscribe_landed_state(), self._on_landed)
        self._watch(self._telemetry.subscribe_position(), self._on_position)
        self._watch(self._telemetry.subscribe_position_velocity_ned(), self._on_local)
        self._watch(self._telemetry.subscribe_attitude_euler(), self._on_attitude)
        self._watch(self._telemetry.subscribe_distance_sensor(), self._on_distance)
        self._watch(self._system.is_connected_state(), self._on_connected)
        self._watch(self._direct.subscribe_message("HEARTBEAT"), self._on_heartbeat)
        self._watch(self._direct.subscribe_message("CURRENT_MODE"), self._on_current_mode)
        self._watch(self._telemetry.subscribe_status_text(), self._on_status_text)
        await self._request_mode_reports(self.cfg.heartbeat_rate_hz)

    async def _request_mode_reports(self, hz: float) -> None:
        """Mode changes reach MAVSDK by HEARTBEAT, at 1 Hz on PX4, which refuses a faster
        HEARTBEAT. PX4 (v1.15+) also sends CURRENT_MODE whenever its status changes, at the rate
        asked for: both are asked for, and whichever comes first counts."""
        for msg_id in (MAVLINK_MSG_ID_HEARTBEAT, MAVLINK_MSG_ID_CURRENT_MODE):
            fields = {
                "target_system": 1, "target_component": 1, "command": MAV_CMD_SET_MESSAGE_INTERVAL, "confirmation": 0,
                "param1": msg_id, "param2": 1e6 / hz, "param3": 0, "param4": 0, "param5": 0, "param6": 0, "param7": 0,
            }
            msg = MavlinkMessage(message_name="COMMAND_LONG", system_id=0, component_id=0, target_system_id=1,
                                 target_component_id=1, fields_json=json.dumps(fields))
            try:
                await self._direct.send_message(msg)
            except Exception as exc:  # not fatal: mode changes are then seen within ~1 s
                log.warning("could not request mode reports (message %d): %s", msg_id, exc)

    def direct_connection(self, receive: tuple[str, ...], component_id: int):
        """A side link's connection carried by this link's own (see mavlink2.DirectConnection)."""
        from mavsdk.plugins.mavlink_direct import MavlinkDirect

        from .mavlink2 import DirectConnection

        if self._system is None:
            raise LinkError("the MAVSDK link is not connected")
        # MAVSDK-Python's asyncio System keeps the synchronous one that plugins are built on as
        # `_system` (its own plugins read it so): the side link's thread needs the blocking plugin.
        return DirectConnection(MavlinkDirect(self._system._system), receive, component_id)

    def _watch(self, gen, handler) -> None:
        async def pump():
            try:
                async for item in gen:
                    handler(item)
            except asyncio.CancelledError:
                raise
            except Exception:
                log.exception("telemetry stream failed")

        self._gens.append(gen)
        self._tasks.append(asyncio.ensure_future(pump()))

    async def wait_ready(self, timeout_s: float = 10.0) -> None:
        """Until position, attitude, mode and the armed state have all been heard (the landing's
        first check reads the armed state: unheard, it reads as disarmed, 'nothing to land')."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            t = self.telemetry
            if (self.history.ready() and t.flight_mode != "UNKNOWN" and math.isfinite(t.latitude_deg)
                    and math.isfinite(t.armed_t)):
                return
            await asyncio.sleep(0.05)
        raise LinkError(f"autopilot on '{self.url}' sends no position, attitude, mode or armed-state telemetry")

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            try:
                await task
            except BaseException:
                pass
        for gen in self._gens:
            try:
                await gen.aclose()
            except BaseException:
                pass
        self._tasks.clear()
        self._gens.clear()
        if self._offboard is not None:
            self._offboard.destroy()
            self._offboard = None
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None

    # ------------------------------------------------------------------ telemetry handlers

    def _on_mode(self, mode) -> None:
        self._heard()
        name = FlightMode(mode).name if not isinstance(mode, FlightMode) else mode.name
        self._mode_is(name)

    def _on_current_mode(self, msg) -> None:
        if msg.component_id != 1 or not self._px4:
            return
        custom = int(json.loads(msg.fields_json).get("custom_mode", 0))
        name = PX4_MODE_NAMES.get(((custom >> 16) & 0xFF, (custom >> 24) & 0xFF), "UNKNOWN")
        if name != self.telemetry.flight_mode:
            self._mode_is(name)

    def _mode_is(self, name: str) -> None:
        t = self.telemetry
        t.flight_mode, t.mode_t = name, time.monotonic()
        if not self._in_control:
            return
        if name == "OFFBOARD":
            self._offboard_seen = True
            return
        if not self._offboard_seen or name in self._expected_modes:
            return
        # Somebody else changed the mode: stop commanding now, before anything else runs.
        self._release()
        now = time.monotonic()
        self.control_loss = ControlLoss(now, name, "mode changed by pilot or autopilot")
        log.warning("mode changed to %s: companion stops commanding", name)
        self._confirm_failsafe(now)

    def _confirm_failsafe(self, now: float) -> None:
        """Mark the control loss as the autopilot's failsafe where the autopilot says so (the mode
        and the status come in separate streams: whichever is heard second decides)."""
        loss, t = self.control_loss, self.telemetry
        if loss is None or loss.failsafe or loss.mode not in FAILSAFE_MODES or t.flight_mode != loss.mode:
            return
        if t.system_status in FAILSAFE_STATES and t.heartbeat_t >= loss.t - FAILSAFE_STATUS_SKEW_S:
            loss.failsafe, loss.why = True, "autopilot failsafe (its heartbeat reports a failsafe state)"
        elif now - self.failsafe_text_t < FAILSAFE_TEXT_WINDOW_S:
            loss.failsafe, loss.why = True, "autopilot failsafe (its STATUSTEXT says so)"
        if loss.failsafe:
            log.warning("%s: %s", loss.mode, loss.why)

    def heard_status_since(self, t0: float) -> bool:
        """Whether a HEARTBEAT (mode, armed, system status) has been heard after t0."""
        return self.telemetry.heartbeat_t > t0

    def _on_heartbeat(self, msg) -> None:
        if msg.component_id != 1:
            return  # the autopilot's own heartbeat only (not a gimbal's, a camera's, ours)
        fields = json.loads(msg.fields_json)
        now = time.monotonic()
        t = self.telemetry
        self._px4 = int(fields.get("autopilot", 0)) == MAV_AUTOPILOT_PX4
        t.system_status, t.heartbeat_t = int(fields.get("system_status", 0)), now
        self._confirm_failsafe(now)

    def _on_status_text(self, st) -> None:
        text = getattr(st, "text", "")
        if FAILSAFE_TEXT.search(text):
            self.failsafe_text_t = time.monotonic()
            log.warning("autopilot: %s", text)
            self._confirm_failsafe(self.failsafe_text_t)

    def _heard(self) -> None:
        """Every message from the autopilot: notes the end of an outage (a silence > OUTAGE_S)."""
        now = time.monotonic()
        if not self._heard_any:  # the first message after connecting ends no outage
            self._heard_any = True
        elif now - self.last_heard_t > OUTAGE_S:
            self.outage_ended_t = now
            log.warning("link back after %.1f s of silence", now - self.last_heard_t)
        self.last_heard_t = now

    def resume_after_failsafe(self) -> None:
        """Forget a failsafe control loss, so that offboard can start again (mission says resume)."""
        if self.control_loss is not None and self.control_loss.failsafe:
            self.control_loss = None

    def _on_armed(self, armed: bool) -> None:
        self.telemetry.armed, self.telemetry.armed_t = bool(armed), time.monotonic()

    def _on_landed(self, state) -> None:
        self.telemetry.landed_state = LandedState(state).name if not isinstance(state, LandedState) else state.name
        self.telemetry.landed_t = time.monotonic()

    def _on_position(self, p) -> None:
        t = self.telemetry
        t.latitude_deg, t.longitude_deg = p.latitude_deg, p.longitude_deg
        t.relative_altitude_m, t.absolute_altitude_m = p.relative_altitude_m, p.absolute_altitude_m
        t.global_t = time.monotonic()

    def _on_local(self, pv) -> None:
        self._heard()
        now = time.monotonic()
        pos = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        vel = (pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s)
        self.telemetry.autopilot_position_ned = pos
        self.telemetry.velocity_error_ned = tuple(float(x) for x in self._velocity_error.update(now, pos, vel))
        if self._smoothing is not None:
            pos = tuple(float(x) for x in self._smoothing.update(now, pos, vel))
        self.telemetry.position_ned = pos
        self.telemetry.velocity_ned = vel
        self.telemetry.local_t = now
        self.history.add_position(now, pos)

    def _on_attitude(self, e) -> None:
        self._heard()
        now = time.monotonic()
        yaw = math.radians(e.yaw_deg)
        self.telemetry.yaw, self.telemetry.attitude_t = yaw, now
        self.history.add_attitude(now, math.radians(e.roll_deg), math.radians(e.pitch_deg), yaw)

    def _on_distance(self, d) -> None:
        self.telemetry.rangefinder_m = d.current_distance_m
        self.telemetry.rangefinder_max_m = d.maximum_distance_m
        self.telemetry.rangefinder_t = time.monotonic()

    def rangefinder(self) -> tuple[float, float] | None:
        """(time, distance m) of the latest valid downward rangefinder reading, or None."""
        t = self.telemetry
        if not math.isfinite(t.rangefinder_m) or t.rangefinder_m <= 0:
            return None
        if math.isfinite(t.rangefinder_max_m) and t.rangefinder_m > t.rangefinder_max_m:
            return None  # out of range
        return t.rangefinder_t, t.rangefinder_m

    def _on_connected(self, connected: bool) -> None:
        self.telemetry.connected = bool(connected)

    # ------------------------------------------------------------------ control

    @property
    def in_control(self) -> bool:
        return self._in_control and self.control_loss is None

    @staticmethod
    def _mavsdk_setpoint(sp: VelocitySetpoint) -> VelocityNedYaw:
        return VelocityNedYaw(sp.north_m_s, sp.east_m_s, sp.down_m_s, sp.yaw_deg)

    async def start_offboard(self, first: VelocitySetpoint) -> None:
        """Stream `first`, switch to OFFBOARD and wait until the autopilot reports it."""
        if self.control_loss is not None:
            raise LinkError("control was taken by the pilot or autopilot; not starting offboard again")
        self._offboard = self._offboard or Offboard(self._system)
        self._expected_modes.discard("OFFBOARD")
        await self._offboard.set_velocity_ned(self._mavsdk_setpoint(first))
        self._in_control = True
        self._offboard_seen = self.telemetry.flight_mode == "OFFBOARD"
        try:
            await self._offboard.start()
        except Exception as exc:
            self._release()
            raise LinkError(f"autopilot refused OFFBOARD: {exc}") from None
        deadline = time.monotonic() + OFFBOARD_CONFIRM_TIMEOUT_S
        while not self._offboard_seen and time.monotonic() < deadline and self.control_loss is None:
            await asyncio.sleep(0.02)
        if not self._offboard_seen:
            self._release()
            raise LinkError(f"autopilot did not report OFFBOARD within {OFFBOARD_CONFIRM_TIMEOUT_S} s")

    async def send(self, sp: VelocitySetpoint) -> bool:
        """One setpoint; False (and nothing sent) if the companion is no longer in control."""
        off = self._offboard
        if not self.in_control or off is None:
            return False
        try:
            await off.set_velocity_ned(self._mavsdk_setpoint(sp))
        except RuntimeError:
            # A mode change by the pilot or the autopilot, heard on MAVSDK's thread while this
            # setpoint was on its way, released control and destroyed the plugin: nothing was
            # sent, and that is no failure of ours (the pilot's mode stands).
            if self.in_control:
                raise
            return False
        self.setpoints_sent += 1
        return True

    def _release(self) -> None:
        """Stop streaming without sending any mode command."""
        self._in_control = False
        off, self._offboard = self._offboard, None
        if off is not None:
            try:
                # Zero first, so a re-send racing the teardown cannot carry motion.
                off.set_velocity_ned_now(VelocityNedYaw(0.0, 0.0, 0.0, math.degrees(self.telemetry.yaw or 0.0)))
            except Exception:
                pass
            off.destroy()

    async def release(self) -> None:
        """Stop streaming setpoints, with no mode command (after touchdown and disarm)."""
        self._release()

    async def hand_over(self, mode: str) -> None:
        """Give the vehicle a defined behaviour (HOLD, LAND or RTL) and stop streaming."""
        self._expected_modes.add(mode)
        command = {"HOLD": self._action.hold, "LAND": self._action.land, "RETURN_TO_LAUNCH": self._action.return_to_launch}[mode]
        try:
            await command()
        finally:
            self._release()

    async def disarm(self) -> None:
        await self._action.disarm()

    async def status_text(self, text: str, severity: str = "info") -> None:
        """One STATUSTEXT, or a few where the text is longer than MAVLink's 50 characters."""
        try:
            for part in split_status_text(text):
                await self._status.send_status_text(SEVERITY[severity], part)
        except Exception as exc:
            log.warning("STATUSTEXT not sent: %s", exc)


def split_status_text(text: str, limit: int = STATUSTEXT_MAX_CHARS, max_parts: int = 3) -> list[str]:
    """Split at word boundaries into pieces of at most `limit` characters; continued pieces
    start with '..' so a ground station's log reads as one message."""
    words, parts, line = text.split(), [], ""
    for w in words:
        candidate = f"{line} {w}" if line else w
        if len(candidate) <= limit:
            line = candidate
            continue
        if line:
            parts.append(line)
        line = (".." + w)[:limit]
    if line:
        parts.append(line)
    return parts[:max_parts] or [""]
