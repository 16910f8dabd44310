"""The landing state machine (after PX4's precland: one enum, one run_state_* and one guarded
switch_to_state_* per state).

    GPS_RETURN -> ACQUIRE -> ALIGN_YAW -> CENTER_DESCEND -> TOUCHDOWN -> LANDED
                    ^  (search)              |   ^    |          |
                    |                        v   |    v          v
                    +------ RETRY_CLIMB <- (lost) SAFETY_HOLD <--+  (pad not clear: climb
                                                       |             to the safe height)
                                                       v (not clear for the timeout)
    any phase: timeout / retries spent / internal error -> FALLBACK (land, hold or RTL)
    any phase: pilot or autopilot changes mode          -> PILOT_OVERRIDE (stop commanding)
    any phase: telemetry silent for 1 s                 -> LINK_LOST (hover; then go on, resume
               after the autopilot's confirmed failsafe, or fall back, as the mission says)
    any phase: the vehicle is on the ground              -> LANDED (final: never a climb or OFFBOARD again)

Each tick the machine reads the target estimate and telemetry and sends one velocity setpoint;
it never reads the camera or MAVSDK directly.
"""

from __future__ import annotations

import asyncio
import enum
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..config import LoadedMission
from ..context import ContextBoard, LandingContext
from ..control.centering import CenteringController, VelocitySetpoint, goto_velocity
from ..errors import LinkError
from ..geometry import geodetic_to_ned, wrap_pi
from ..pipeline import PerceptionPipeline
from ..safety.checker import AlwaysClear, SafetyChecker
from ..vehicle.link import VehicleLink
from .triggers import TriggerError, trigger_of

log = logging.getLogger("companion.landing")

# Named constants, with units.
POSITION_REACHED_VERTICAL_M = 1.0
ALIGN_SETTLE_S = 0.5
TELEMETRY_STALE_S = 1.0
# A failsafe reported this soon after a silence of the link is taken as the offboard-loss failsafe
# of that outage (resume or fall back, as the mission says); later, as the autopilot's own decision.
FAILSAFE_AFTER_OUTAGE_S = 3.0
SEARCH_REACHED_M = 1.0
RETRY_REACHED_M = 0.5
TOUCHDOWN_NO_PAUSE_BELOW_M = 0.08
# Contact seen in the vehicle's own state (after an outage in the touchdown, where the autopilot
# does not report a landed state): this close to the pad and not moving vertically.
CONTACT_HEIGHT_M = 0.1
CONTACT_VERTICAL_SPEED_M_S = 0.1
# Contact in the final descent: commanded down, yet not descending, for this long. The height
# estimate cannot tell (PX4's EKF height was up to a metre off near the ground in SITL, and a
# vehicle need not have a rangefinder); the vehicle's own vertical speed can. After contact the descent setpoint
# stays on, level, with nothing sideways: PX4's land detector needs a commanded descent of at
# least 1.1 x LNDMC_Z_VEL_MAX (0.28 m/s by default), no vertical movement and low thrust, which
# its velocity loop reaches by winding down against the ground.
CONTACT_STALL_S = 0.3
CONTACT_STALL_SPEED_M_S = 0.25  # PX4's LNDMC_Z_VEL_MAX: slower than this is "no vertical movement"
TOUCHDOWN_MIN_DESCENT_S = 0.6
TOUCHDOWN_LATE_S = 0.5  # past the time the commit height takes at the touchdown speed, plus this
TOUCHDOWN_PAUSE_BUDGET_S = 2.0  # gust pauses in the final descent, all together
COMMIT_WAIT_S = 1.0  # centred below the commit height, the drift rule waited on this long at most
BLIND_RISE_SPEED_M_S = 0.2  # below the commit height, not committed and the pad out of view: back up
# The autopilot should declare the landing within about LNDMC_TRIG_TIME (1 s) of contact; if it
# has not after this, its LAND mode finishes on the ground (not a blind landing: we are down).
CONTACT_HANDOVER_S = 5.0
# Link back after an outage that began in the final descent: the vehicle is on the ground or
# within centimetres of it, and out of the camera's view of the pad. The state heard since is
# given this long to show the contact (the first samples after a silence are few and noisy); then
# the autopilot's LAND finishes it in place. Never a resume there: it would climb to see the pad.
CONTACT_AFTER_OUTAGE_S = 1.0
# The landing error the companion reports is its own estimate (pad estimate against its own
# position), not the truth; these make it one not to trust in the flight record.
ESTIMATE_DOUBT_NIS = 9.0  # median normalised innovation; ~2.4 when measurements agree
ESTIMATE_DOUBT_SIGMA_M = 0.10


class Phase(enum.Enum):
    IDLE = "idle"
    WAIT_TRIGGER = "wait_trigger"
    GPS_RETURN = "gps_return"
    ACQUIRE = "acquire"
    ALIGN_YAW = "align_yaw"
    CENTER_DESCEND = "center_descend"
    SAFETY_HOLD = "safety_hold"
    LINK_LOST = "link_lost"
    RETRY_CLIMB = "retry_climb"
    TOUCHDOWN = "touchdown"
    LANDED = "landed"
    FALLBACK = "fallback"
    PILOT_OVERRIDE = "pilot_override"
    ABORTED = "aborted"  # could not take control at all; the vehicle was never commanded


TERMINAL = {Phase.LANDED, Phase.FALLBACK, Phase.PILOT_OVERRIDE, Phase.ABORTED}
FALLBACK_MODES = {"land": "LAND", "hold": "HOLD", "rtl": "RETURN_TO_LAUNCH"}


@dataclass
class Transition:
    t: float
    phase: Phase
    reason: str


@dataclass
class LandingResult:
    outcome: Phase
    reason: str
    transitions: list[Transition]
    retries: int
    holds: int
    started_t: float
    ended_t: float
    # Which source gave the height above the pad, per measurement (PnP, similar triangles, rangefinder).
    height_sources: dict[str, int] = field(default_factory=dict)
    # What the safety checker saw (obstacle tracks and their closest approach), where it says.
    safety: dict = field(default_factory=dict)
    # What perception did with the frames (PerceptionPipeline.counters), and the frame -> setpoint latency.
    perception: dict = field(default_factory=dict)
    # Where it came down by the companion's own estimate, what that rests on, and whether to trust it.
    landing_estimate: dict = field(default_factory=dict)

    @property
    def landed(self) -> bool:
        return self.outcome is Phase.LANDED

    def time_per_phase(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for a, b in zip(self.transitions, self.transitions[1:] + [Transition(self.ended_t, self.outcome, "")]):
            out[a.phase.value] = out.get(a.phase.value, 0.0) + (b.t - a.t)
        return out


def square_spiral(centre: np.ndarray, spacing: float, max_radius: float) -> list[np.ndarray]:
    """Waypoints of a square spiral (N, E) around centre, legs growing by `spacing`."""
    pts = [np.array(centre, float)]
    p = np.array(centre, float)
    directions = [np.array([0.0, 1.0]), np.array([1.0, 0.0]), np.array([0.0, -1.0]), np.array([-1.0, 0.0])]
    leg, i = 1, 0
    while True:
        for _ in range(2):
            p = p + directions[i % 4] * leg * spacing
            if np.max(np.abs(p - centre)) > max_radius:
                return pts
            pts.append(p.copy())
            i += 1
        leg += 1


@dataclass
class _Context:
    """Per-phase scratch state, reset on every transition."""

    entered_t: float = 0.0
    measurements_at_entry: int = 0
    waypoints: list = field(default_factory=list)
    waypoint_index: int = 0
    settled_since: float | None = None
    clear_since: float | None = None
    last_reason: str = ""
    hold_position: np.ndarray | None = None
    target: np.ndarray | None = None
    heading_seen_t: float | None = None  # align_yaw: when the pad's heading was first known
    stalled_since: float | None = None  # touchdown: commanded down but not descending, since
    down_since: float | None = None  # touchdown: commanded down without a break, since
    below_commit_since: float | None = None  # center_descend: centred below the commit height, since
    contact_t: float | None = None  # touchdown: ground contact seen in the vehicle's own state
    near_ground_estimate: dict | None = None  # touchdown: estimate_landing() as it first came within CONTACT_HEIGHT_M
    descended_s: float = 0.0  # touchdown: time spent descending (not paused)
    tick_t: float | None = None  # touchdown: the previous tick
    commit_height_m: float = 0.0  # touchdown: the height it committed at
    link_back_t: float | None = None  # link_lost: when the autopilot's state was heard again


class LandingStateMachine:
    def __init__(self, loaded: LoadedMission, link: VehicleLink, pipeline: PerceptionPipeline,
                 safety: SafetyChecker | None = None, on_transition=None, recorder=None, stop_requested=None,
                 watchers=(), context=None):
        """stop_requested: an asyncio.Event; once set (SIGTERM), the vehicle is handed to the
        mission's fallback and the landing ends. watchers: other perception tasks (obstacles)
        whose failure (their .error) is an internal failure of the landing."""
        self.context = context if context is not None else ContextBoard()
        self.loaded = loaded
        self.m = loaded.mission
        self.vehicle = loaded.vehicle
        self.link = link
        self.pipeline = pipeline
        self.safety = safety or AlwaysClear()
        self.on_transition = on_transition
        self.recorder = recorder
        self.stop_requested = stop_requested
        self.watchers = tuple(watchers)
        self.centering = CenteringController(self.m.descent, self.vehicle)
        self.phase = Phase.IDLE
        self.ctx = _Context()
        self.transitions: list[Transition] = []
        self.retries = 0
        self.holds = 0
        self.reason = ""
        self._status_tasks: set[asyncio.Task] = set()
        self.pad_expected_ned: np.ndarray | None = None
        self.ground_down_m: float | None = None  # local-frame down coordinate of the ground at home
        self.started_t = time.monotonic()
        self.RUNNERS = {
            Phase.GPS_RETURN: self.run_state_gps_return,
            Phase.ACQUIRE: self.run_state_acquire,
            Phase.ALIGN_YAW: self.run_state_align_yaw,
            Phase.CENTER_DESCEND: self.run_state_center_descend,
            Phase.SAFETY_HOLD: self.run_state_safety_hold,
            Phase.RETRY_CLIMB: self.run_state_retry_climb,
            Phase.TOUCHDOWN: self.run_state_touchdown,
            Phase.LINK_LOST: self.run_state_link_lost,
        }
        self.link_lost_from: Phase | None = None
        self.landing_estimate: dict = {}  # estimate_landing() at touchdown
        self.last_setpoint: VelocitySetpoint | None = None
        # Frame -> setpoint latency: from a measured frame's arrival to the first setpoint sent after it (s).
        self.frame_to_setpoint_s: list[float] = []
        self._latency_arrival: float | None = None

    # ------------------------------------------------------------------ helpers

    @staticmethod
    def now() -> float:
        return time.monotonic()

    def position(self) -> np.ndarray:
        return np.array(self.link.telemetry.position_ned, dtype=float)

    def elapsed(self) -> float:
        return self.now() - self.ctx.entered_t

    def fresh_estimate(self, max_age_s: float):
        est = self.pipeline.estimate
        if est is None or est.age(self.now()) > max_age_s:
            return None
        return est

    def velocity_error(self) -> np.ndarray:
        """How far off the autopilot's velocity is (NED, m/s; zero where unknown): its loop holds
        the setpoint against it, so the vehicle moves at the setpoint less this."""
        e = np.asarray(self.link.telemetry.velocity_error_ned, float)
        return e if np.all(np.isfinite(e)) else np.zeros(3)

    def centring_command(self, error: np.ndarray, height: float, est) -> np.ndarray:
        return self.centering.command(self.now(), error, height, est.velocity_ne, self.link.telemetry.velocity_ned,
                                      self.velocity_error()[:2])

    def height_above_pad(self) -> float:
        est = self.pipeline.estimate
        pos = self.position()
        if est is not None:
            return float(est.position_ned[2] - pos[2])
        return float(self.ground_down_m - pos[2])

    def pad_heading_deg(self) -> float:
        est = self.pipeline.estimate
        return math.degrees(est.heading) if est is not None and est.heading_known else self.m.pad.heading_deg

    async def send(self, vel: np.ndarray, yaw_deg: float) -> None:
        v = self.vehicle
        h = np.asarray(vel[:2], float)
        n = float(np.linalg.norm(h))
        if n > v.max_horizontal_speed_m_s:
            h = h * v.max_horizontal_speed_m_s / n
        vd = float(np.clip(vel[2], -v.max_climb_speed_m_s, v.max_descent_speed_m_s))
        sp = VelocitySetpoint(float(h[0]), float(h[1]), vd, float(yaw_deg))
        self.last_setpoint = sp
        await self.link.send(sp)
        arrival = getattr(self.pipeline, "measured_arrival", None)
        if arrival is not None and arrival != self._latency_arrival:
            self._latency_arrival = arrival
            self.frame_to_setpoint_s.append(self.now() - arrival)
        if self.recorder is not None:
            self.recorder.control(self.phase.value, self.position(), sp, self.pipeline.estimate)

    def announce(self, text: str, severity: str = "info") -> None:
        log.log(logging.WARNING if severity in ("warning", "error", "critical") else logging.INFO, "%s", text)
        task = asyncio.ensure_future(self.link.status_text(text, severity))
        self._status_tasks.add(task)
        task.add_done_callback(self._status_tasks.discard)

    def _enter(self, phase: Phase, reason: str, severity: str = "info") -> None:
        self.phase = phase
        self.ctx = _Context(entered_t=self.now(), measurements_at_entry=self.pipeline.detections)
        self.transitions.append(Transition(self.ctx.entered_t, phase, reason))
        self.announce(f"PL {phase.value}: {reason}", severity)
        if self.recorder is not None:
            self.recorder.event("transition", reason, phase=phase.value)
        if self.on_transition is not None:
            self.on_transition(phase, reason)

    def _timed_out(self, limit_s: float) -> bool:
        return self.elapsed() > limit_s

    async def _phase_timeout(self, limit_s: float) -> bool:
        if not self._timed_out(limit_s):
            return False
        await self.switch_to_retry_climb(f"{self.phase.value} timed out after {limit_s:.0f} s")
        return True

    # ------------------------------------------------------------------ switch_to_state_*

    async def switch_to_gps_return(self) -> bool:
        t = self.link.telemetry
        if not t.armed or t.landed_state == "ON_GROUND":
            self._enter(Phase.ABORTED, "vehicle is not flying: nothing to land", "error")
            return False
        pos = self.position()
        if not np.all(np.isfinite(pos)) or not math.isfinite(t.latitude_deg):
            self._enter(Phase.ABORTED, "no position estimate", "error")
            return False
        pad = self.m.pad
        rel = geodetic_to_ned(pad.latitude_deg, pad.longitude_deg, t.absolute_altitude_m,
                              (t.latitude_deg, t.longitude_deg, t.absolute_altitude_m))
        self.ground_down_m = float(pos[2] + t.relative_altitude_m)
        self.pad_expected_ned = np.array([pos[0] + rel[0], pos[1] + rel[1], self.ground_down_m])
        try:
            await self.link.start_offboard(VelocitySetpoint(0.0, 0.0, 0.0, math.degrees(t.yaw)))
        except LinkError as exc:
            self._enter(Phase.ABORTED, str(exc), "error")
            return False
        self._enter(Phase.GPS_RETURN, f"to pad at {self.m.approach.altitude_m:.0f} m")
        self.ctx.target = np.array([*self.pad_expected_ned[:2], self.ground_down_m - self.m.approach.altitude_m])
        return True

    async def switch_to_acquire(self, reason: str) -> bool:
        self._enter(Phase.ACQUIRE, reason)
        est = self.pipeline.estimate
        centre = est.position_ned[:2] if est is not None else self.pad_expected_ned[:2]
        s = self.m.acquisition.search
        self.ctx.waypoints = square_spiral(centre, s.leg_spacing_m, s.max_radius_m)
        self.ctx.hold_position = self.position()
        return True

    async def switch_to_align_yaw(self, reason: str) -> bool:
        if self.fresh_estimate(self.m.descent.target_lost_timeout_s) is None:
            return False
        self.centering.reset()
        self._enter(Phase.ALIGN_YAW, reason)
        self.ctx.hold_position = self.position()
        return True

    async def switch_to_center_descend(self, reason: str) -> bool:
        if self.fresh_estimate(self.m.descent.target_lost_timeout_s) is None:
            return False
        if self.phase is Phase.SAFETY_HOLD:
            # The hold flew its own setpoints: the PID's integral and the gust observer's model of
            # the last command are from before it.
            self.centering.reset()
        self._enter(Phase.CENTER_DESCEND, reason)
        return True

    async def switch_to_safety_hold(self, reason: str) -> bool:
        self.holds += 1
        self._enter(Phase.SAFETY_HOLD, reason, "warning")
        # Stop where we are; below the safe height, climb to it (out of reach, a wider view).
        pos = self.position()
        est = self.pipeline.estimate
        ground = est.position_ned[2] if est is not None else self.ground_down_m
        pos[2] = min(pos[2], ground - self.m.safety.safe_height_m)
        self.ctx.hold_position = pos
        return True

    async def switch_to_retry_climb(self, reason: str) -> bool:
        if self.retries >= self.m.retry.max_retries:
            await self.switch_to_fallback(f"{reason}; {self.retries} retries used")
            return False
        self.retries += 1
        self._enter(Phase.RETRY_CLIMB, f"{reason} (retry {self.retries}/{self.m.retry.max_retries})", "warning")
        est = self.pipeline.estimate
        pos = self.position()
        ground = est.position_ned[2] if est is not None else self.ground_down_m
        centre = est.position_ned[:2] if est is not None else pos[:2]
        self.ctx.target = np.array([centre[0], centre[1], min(pos[2], ground - self.m.retry.climb_to_height_m)])
        return True

    async def switch_to_touchdown(self, reason: str) -> bool:
        height = self.height_above_pad()
        self._enter(Phase.TOUCHDOWN, reason)
        self.ctx.commit_height_m = max(height, 0.0)
        return True

    def estimate_landing(self) -> dict:
        """The touchdown point against the pad as the companion knows it: its pad estimate (vision,
        or the surveyed position without one) against its own position estimate, never the truth;
        with the reasons, if any, not to trust it (a GPS that wandered moves both)."""
        est = self.pipeline.estimate
        pos = self.position()
        if est is None:
            off = float(np.linalg.norm(self.pad_expected_ned[:2] - pos[:2])) if self.pad_expected_ned is not None else None
            return {"error_m": off, "basis": "surveyed pad position against the vehicle's position estimate",
                    "trusted": False, "doubts": ["the pad was never seen"]}
        doubts = []
        age = est.age(self.now())
        if age > self.m.descent.blind_estimate_max_age_s:
            doubts.append(f"last pad measurement {age:.1f} s before touchdown")
        if est.horizontal_sigma_m > ESTIMATE_DOUBT_SIGMA_M:
            doubts.append(f"pad estimate sigma {est.horizontal_sigma_m * 100:.0f} cm")
        if est.consistency_nis > ESTIMATE_DOUBT_NIS:
            doubts.append(f"pad measurements disagree with the estimate (median NIS {est.consistency_nis:.0f}, about 2.4 "
                          "when consistent): the vehicle's position estimate is moving under it")
        if est.restarts:
            doubts.append(f"the pad estimate restarted {est.restarts} times (the pad jumped in the local frame)")
        off = float(np.linalg.norm(est.position_ned[:2] - pos[:2]))
        return {"error_m": round(off, 4), "basis": "the companion's pad estimate against its position estimate (not the truth)",
                "trusted": not doubts, "doubts": doubts}

    @staticmethod
    def where_it_came_down(le: dict) -> str:
        if le["error_m"] is None:
            return "position against the pad unknown"
        what = "from the pad centre by the companion's estimate" if le["doubts"] != ["the pad was never seen"] \
            else "from the surveyed pad position (pad never seen)"
        trust = "" if le["trusted"] else f" (not to be trusted: {le['doubts'][0]})"
        return f"{le['error_m'] * 100:.0f} cm {what}{trust}"

    def touchdown_evidence(self) -> str | None:
        """Why the vehicle counts as on the ground (None: it does not). After an outage, only state
        heard since the link came back counts (what was heard before it is out of date)."""
        t = self.link.telemetry
        stale = self._telemetry_stale() or not self._status_heard_since(self.ctx.entered_t)
        if self.phase is Phase.LINK_LOST and stale:
            return None
        if t.landed_state == "ON_GROUND":
            return "the autopilot reports the vehicle on the ground"
        low = self.phase in (Phase.TOUCHDOWN, Phase.LINK_LOST) or self.height_above_pad() < self.m.touchdown.commit_height_m
        if not t.armed and low:  # (disarmed high up is no landing: a kill switch, not a touchdown)
            return "the vehicle is disarmed"
        if self.phase is Phase.LINK_LOST and self.link_lost_from is Phase.TOUCHDOWN:
            vz = float(t.velocity_ned[2])
            if self.height_above_pad() < CONTACT_HEIGHT_M and abs(vz) < CONTACT_VERTICAL_SPEED_M_S:
                return "contact seen in the vehicle's own state (at the pad's height, not descending)"
        return None

    def _status_heard_since(self, t0: float) -> bool:
        t = self.link.telemetry
        heard = getattr(self.link, "heard_status_since", None)
        heartbeat = heard(t0) if heard is not None else t.mode_t > t0
        # The landed state counts only where the autopilot sends it at all.
        landed = t.landed_t > t0 or t.landed_t == -math.inf
        return heartbeat and t.armed_t > t0 and landed

    def touchdown_estimate(self) -> dict:
        """Where it came down, as it came down: the estimate as the vehicle first came within
        CONTACT_HEIGHT_M, else at the contact seen in its own state, else now. On the ground the
        autopilot's position wanders (PX4 SIH: decimetres before its land detector declares)."""
        if self.phase is Phase.TOUCHDOWN:
            if self.ctx.near_ground_estimate is not None:
                return self.ctx.near_ground_estimate
            if self.ctx.contact_t is not None and self.landing_estimate:
                return self.landing_estimate
        return self.estimate_landing()

    async def switch_to_landed(self, reason: str) -> bool:
        self.landing_estimate = self.touchdown_estimate()
        self._enter(Phase.LANDED, f"{reason}; {self.where_it_came_down(self.landing_estimate)}")
        await self.link.send(VelocitySetpoint(0.0, 0.0, 0.0, math.degrees(self.link.telemetry.yaw)))
        loss = self.link.control_loss
        if loss is not None and not loss.failsafe:
            # The pilot has the vehicle: no disarm from here (the autopilot's auto-disarm applies).
            await self.link.release()
            return True
        if self.link.telemetry.armed:
            try:
                await self.link.disarm()
            except Exception as exc:  # the autopilot's own auto-disarm still applies
                log.warning("disarm refused (%s): handing over in LAND", exc)
                await self.link.hand_over("LAND")
                return True
        await self.link.release()
        return True

    async def switch_to_fallback(self, reason: str, action: str | None = None) -> bool:
        """Hand the vehicle to the mission's fallback (or `action`: land, hold, rtl)."""
        loss = self.link.control_loss
        if loss is not None and not loss.failsafe:
            # The pilot has the vehicle in a mode of their own: that is its defined behaviour, and
            # no fallback of ours is commanded over it, whatever went wrong on this side.
            log.error("%s; the pilot's %s stands, no fallback commanded", reason, loss.mode)
            return await self.switch_to_pilot_override()
        action = action or self.m.fallback
        mode = FALLBACK_MODES[action]
        self._enter(Phase.FALLBACK, f"{reason}: {action}", "warning")
        self.reason = reason
        try:
            await self.link.hand_over(mode)
        except Exception as exc:
            log.error("fallback %s refused (%s); trying LAND", mode, exc)
            try:
                await self.link.hand_over("LAND")
            except Exception:
                # The link has stopped streaming: the autopilot's offboard-loss failsafe takes over.
                log.error("LAND refused too: the autopilot's offboard-loss failsafe will act")
        return True

    async def abort_safety_hold(self) -> bool:
        """A hold that timed out: to safety.abort_to, never LAND onto what blocked the pad."""
        s = self.m.safety
        action = self.m.fallback if s.abort_to == "fallback" else s.abort_to
        why = f"abort, pad not clear for {s.hold_timeout_s:g} s ({self.ctx.last_reason})"
        if action == "land":
            action, why = "hold", why + ", not landing on it"
        return await self.switch_to_fallback(why, action)

    async def switch_to_pilot_override(self) -> bool:
        loss = self.link.control_loss
        self._enter(Phase.PILOT_OVERRIDE, f"mode changed to {loss.mode}; companion stopped", "warning")
        self.reason = loss.why
        return True

    # ------------------------------------------------------------------ run_state_*

    async def run_state_gps_return(self) -> None:
        a = self.m.approach
        pos = self.position()
        target = self.ctx.target
        horiz = float(np.linalg.norm(target[:2] - pos[:2]))
        if horiz < a.acceptance_radius_m and abs(target[2] - pos[2]) < POSITION_REACHED_VERTICAL_M:
            await self.switch_to_acquire("arrived over the pad's position")
            return
        if self._timed_out(a.timeout_s):
            await self.switch_to_fallback(f"pad position not reached in {a.timeout_s:.0f} s")
            return
        vel = goto_velocity(pos, target, a.speed_m_s, self.vehicle.max_climb_speed_m_s)
        await self.send(vel, self.m.pad.heading_deg)

    def _confirmed(self) -> bool:
        est = self.fresh_estimate(self.m.descent.target_lost_timeout_s)
        new = self.pipeline.detections - self.ctx.measurements_at_entry
        return est is not None and new >= self.m.acquisition.confirm_detections

    async def run_state_acquire(self) -> None:
        acq = self.m.acquisition
        pos = self.position()
        if self._confirmed():
            est = self.pipeline.estimate
            error = est.position_ned[:2] - pos[:2]
            if np.linalg.norm(error) < acq.centre_radius_m:
                await self.switch_to_align_yaw(f"pad seen ({self.pipeline.detections} detections), centred")
                return
            # Seen: fly over it at the current height.
            vel = goto_velocity(pos, np.array([*est.position_ned[:2], self.ctx.hold_position[2]]),
                                acq.search.speed_m_s, self.vehicle.max_climb_speed_m_s)
            await self.send(vel, self.pad_heading_deg())
            return
        if self._timed_out(acq.timeout_s):
            await self.switch_to_fallback(f"pad not found in {acq.timeout_s:.0f} s")
            return
        # Not seen: square spiral around the expected position.
        wps = self.ctx.waypoints
        i = min(self.ctx.waypoint_index, len(wps) - 1)
        target = np.array([wps[i][0], wps[i][1], self.ctx.hold_position[2]])
        if np.linalg.norm(target[:2] - pos[:2]) < SEARCH_REACHED_M and self.ctx.waypoint_index < len(wps):
            self.ctx.waypoint_index += 1
            if self.ctx.waypoint_index == 2:
                self.announce("PL acquire: pad not in view, searching", "notice")
        vel = goto_velocity(pos, target, acq.search.speed_m_s, self.vehicle.max_climb_speed_m_s)
        await self.send(vel, self.m.pad.heading_deg)

    async def run_state_align_yaw(self) -> None:
        est = self.fresh_estimate(self.m.descent.target_lost_timeout_s)
        if est is None:
            await self.switch_to_retry_climb("pad lost during yaw alignment")
            return
        al = self.m.alignment
        if not est.heading_known:
            if await self._phase_timeout(al.heading_search_timeout_s):
                return
        else:
            # The alignment's own time starts once the heading is known.
            self.ctx.heading_seen_t = self.ctx.heading_seen_t or self.now()
            if self.now() - self.ctx.heading_seen_t > al.timeout_s:
                await self.switch_to_retry_climb(f"{self.phase.value} timed out after {al.timeout_s:.0f} s")
                return
        pos = self.position()
        error = est.position_ned[:2] - pos[:2]
        height = self.height_above_pad()
        vel_h = self.centring_command(error, height, est)
        if not est.heading_known:
            # The pad's heading shows only from closer (the pattern pad's triangle): descend, centred.
            floor = al.heading_search_min_height_m
            centred = self.centering.inside_cone(error, height)
            vz = self.centering.descent_speed(height) if centred and height > floor else 0.0
            self.ctx.hold_position = pos.copy()  # hold the height reached once the heading is seen
            await self.send(np.array([vel_h[0], vel_h[1], vz]), self.pad_heading_deg())
            return
        vz = goto_velocity(pos, self.ctx.hold_position, 1.0, self.vehicle.max_climb_speed_m_s)[2]
        heading = math.degrees(est.heading)
        yaw_err = abs(math.degrees(wrap_pi(math.radians(heading) - self.link.telemetry.yaw)))
        if yaw_err < self.m.alignment.tolerance_deg:
            self.ctx.settled_since = self.ctx.settled_since or self.now()
            if self.now() - self.ctx.settled_since > ALIGN_SETTLE_S:
                await self.switch_to_center_descend(f"aligned with pad heading {heading % 360:.0f} deg")
                return
        else:
            self.ctx.settled_since = None
        await self.send(np.array([vel_h[0], vel_h[1], vz]), heading)

    async def run_state_center_descend(self) -> None:
        d = self.m.descent
        height = self.height_above_pad()
        blind = height < d.blind_below_height_m
        est = self.fresh_estimate(d.blind_estimate_max_age_s if blind else d.target_lost_timeout_s)
        if est is None:
            await self.switch_to_retry_climb(f"pad lost for > {d.target_lost_timeout_s} s at {height:.1f} m")
            return
        verdict = self.safety.assess(self.now(), height)
        if verdict.hold:
            await self.switch_to_safety_hold(verdict.reason)
            return
        if await self._phase_timeout(d.timeout_s):
            return
        pos = self.position()
        error = est.position_ned[:2] - pos[:2]
        # The pad's own velocity (a pad on a moving vehicle) is fed forward, the PID closes the rest
        # and the gust observer takes out the push the autopilot's loop has not.
        vel_h = self.centring_command(error, height, est)
        centred = self.centering.inside_cone(error, height)
        certain = est.horizontal_sigma_m < self.centering.cone_radius(height)
        recent = blind or est.age(self.now()) < d.max_estimate_age_s
        if height < self.m.touchdown.commit_height_m and centred and verdict.clear:
            # Commit only if, drifting as it is now, the vehicle would still touch down centred:
            # gusts move it during the last half metre too.
            t_go = height / self.m.touchdown.speed_m_s
            moving = np.asarray(self.link.telemetry.velocity_ned[:2], float) - self.velocity_error()[:2]
            drift = (moving - est.velocity_ne) * t_go
            # Waiting below the commit height is waiting blind (the pad leaves the view there), so
            # the wait for a calm moment is short.
            self.ctx.below_commit_since = self.ctx.below_commit_since or self.now()
            waited = self.now() - self.ctx.below_commit_since > COMMIT_WAIT_S
            if self.centering.inside_cone(error - drift, height) or waited:
                await self.switch_to_touchdown(f"{height:.2f} m above pad, {np.linalg.norm(error) * 100:.0f} cm off by the estimate")
                return
        # No recent evidence that the pad is clear pauses the descent (the hold follows if it lasts).
        vz = self.centering.descent_speed(height) if (centred and certain and recent and verdict.clear) else 0.0
        if height < self.m.touchdown.commit_height_m:
            # Below the commit height and not committed: wait there, centring, until the commit
            # rule holds (COMMIT_WAIT_S at most once centred); lower down the camera loses the pad.
            # Waiting blind is drifting blind (the autopilot's velocity error moves the vehicle
            # decimetres a second, unseen): out of view, rise back into it.
            vz = min(vz, 0.0) if est.age(self.now()) < d.max_estimate_age_s else -BLIND_RISE_SPEED_M_S
        await self.send(np.array([vel_h[0], vel_h[1], vz]), self.pad_heading_deg())

    async def run_state_safety_hold(self) -> None:
        s = self.m.safety
        verdict = self.safety.assess(self.now(), self.height_above_pad())
        if verdict.clear:
            self.ctx.clear_since = self.ctx.clear_since or self.now()
            if self.now() - self.ctx.clear_since >= s.clear_for_s:
                if await self.switch_to_center_descend(f"pad clear for {s.clear_for_s:.0f} s, resuming"):
                    return
                await self.switch_to_retry_climb("pad lost during the safety hold")
                return
        else:
            self.ctx.clear_since = None
            self.ctx.last_reason = verdict.reason
        if self._timed_out(s.hold_timeout_s):
            await self.abort_safety_hold()
            return
        pos = self.position()
        est = self.pipeline.estimate
        target = self.ctx.hold_position.copy()
        if est is not None and est.age(self.now()) < self.m.descent.target_lost_timeout_s:
            target[:2] = est.position_ned[:2]
        sway, sway_velocity = self._hold_sway()
        vel = goto_velocity(pos, target + sway, 1.0, self.vehicle.max_climb_speed_m_s) + sway_velocity
        await self.send(vel, self.pad_heading_deg())

    def _hold_sway(self) -> tuple[np.ndarray, np.ndarray]:
        """(offset, its velocity), NED: a slow sway across the pad while holding, so that the camera
        keeps moving and the landing-zone check keeps measuring what stands there by its parallax
        (a hovering camera sees no parallax: what stood there could not be told from what left)."""
        s = self.m.safety
        if not s.zone.enabled or s.hold_sway_m <= 0:
            return np.zeros(3), np.zeros(3)
        w = 2 * math.pi / s.hold_sway_period_s
        phase = w * self.elapsed()
        # Once the pad is clear the sway dies down, so that the descent resumes from still air.
        amplitude = s.hold_sway_m
        if self.ctx.clear_since is not None:
            amplitude *= max(0.0, 1.0 - (self.now() - self.ctx.clear_since) / (0.5 * s.clear_for_s))
        across = math.radians(self.pad_heading_deg() + 90.0)
        axis = np.array([math.cos(across), math.sin(across), 0.0])
        return axis * amplitude * math.sin(phase), axis * amplitude * w * math.cos(phase)

    async def run_state_retry_climb(self) -> None:
        r = self.m.retry
        pos = self.position()
        target = self.ctx.target
        if abs(target[2] - pos[2]) < RETRY_REACHED_M:
            await self.switch_to_acquire(f"climbed to {r.climb_to_height_m:.0f} m, looking again")
            return
        if self._timed_out(r.timeout_s):
            await self.switch_to_fallback(f"retry climb not completed in {r.timeout_s:.0f} s")
            return
        vel = goto_velocity(pos, target, 1.0, self.vehicle.max_climb_speed_m_s)
        await self.send(vel, self.pad_heading_deg())

    async def run_state_touchdown(self) -> None:
        if self._timed_out(self.m.touchdown.timeout_s):
            await self.switch_to_fallback(f"no touchdown detected in {self.m.touchdown.timeout_s:.0f} s")
            return
        est = self.pipeline.estimate
        pos = self.position()
        height = self.height_above_pad()
        verdict = self.safety.assess(self.now(), height)
        if verdict.hold and verdict.cause != "no_evidence":
            # Something seen on the pad in the last half metre still counts: climb out.
            await self.switch_to_safety_hold(verdict.reason)
            return
        speed = self.m.touchdown.speed_m_s
        if self.ctx.near_ground_estimate is None and height < CONTACT_HEIGHT_M:
            self.ctx.near_ground_estimate = self.estimate_landing()  # see touchdown_estimate
        if self._ground_contact():
            if self.now() - self.ctx.contact_t > CONTACT_HANDOVER_S:
                await self.switch_to_landed_on_contact()
                return
            # On the ground: keep pressing down, nothing sideways, so the autopilot's land
            # detector sees a commanded descent that does not happen.
            await self.send(np.array([0.0, 0.0, speed]), self.pad_heading_deg())
            return
        error = est.position_ned[:2] - pos[:2]
        vel_h = self.centring_command(error, height, est)
        # A gust that pushes the vehicle well off the pad pauses the final descent until it is
        # back. Not once it has descended for longer than the commit height takes: by then the
        # legs are all but down, and the height estimate (the autopilot's, blind) cannot tell.
        # Pauses have a budget too: on the ground the error the estimate shows can wander out of
        # the cone for good (the autopilot's velocity is not zero there), and a pause for ever
        # would never let the autopilot declare the landing.
        due_s = self.ctx.commit_height_m / speed + TOUCHDOWN_LATE_S
        due_down = self.ctx.descended_s > due_s or self.elapsed() > due_s + TOUCHDOWN_PAUSE_BUDGET_S
        # Only a push that the detector sees pauses: out of view the error shown is the estimate's
        # drift as much as the vehicle's, and a pause there is more time drifting blind. Followed
        # (not detected) poses steer the descent but do not pause it: below the detector's floor
        # a pause is a hover a few decimetres up, where PX4's loop circled the pad by 10 cm for
        # the whole pause budget (SIH) instead of settling.
        seen = self.now() - self.pipeline.last_detection_t < self.m.descent.max_estimate_age_s
        pause = (seen and not due_down and height > TOUCHDOWN_NO_PAUSE_BELOW_M
                 and not self.centering.inside_cone(error, height))
        if due_down:
            vel_h = np.zeros(2)  # nothing sideways on legs that may be down (it would slide)
        vz = 0.0 if pause else speed
        now = self.now()
        if vz > 0.0 and self.ctx.tick_t is not None:
            self.ctx.descended_s += min(now - self.ctx.tick_t, 0.1)
        self.ctx.tick_t = now
        await self.send(np.array([vel_h[0], vel_h[1], vz]), self.pad_heading_deg())

    def _ground_contact(self) -> bool:
        """Whether the vehicle is on the ground by its own state: told to descend, it has been
        slower than PX4's own 'no vertical movement' bound for CONTACT_STALL_S (a pause for a
        gust does not count: it tells the vehicle not to descend)."""
        c = self.ctx
        if c.contact_t is not None:
            return True
        now = self.now()
        last = self.last_setpoint
        told_down = last is not None and last.down_m_s >= 0.5 * self.m.touchdown.speed_m_s
        if not told_down:
            c.down_since = None
        else:
            c.down_since = c.down_since or now
        vz = float(self.link.telemetry.velocity_ned[2])
        # Told down without a break for long enough that the autopilot has answered (after a
        # pause, the first tenths of a second of a descent are slow in the air too).
        answered = c.down_since is not None and now - c.down_since >= TOUCHDOWN_MIN_DESCENT_S
        if not answered or abs(vz) > CONTACT_STALL_SPEED_M_S:
            c.stalled_since = None
            return False
        c.stalled_since = c.stalled_since or now
        if now - c.stalled_since < CONTACT_STALL_S:
            return False
        self.landing_estimate = self.touchdown_estimate()
        c.contact_t = now
        log.info("ground contact: commanded down at %.2f m/s, vertical speed %.2f m/s", last.down_m_s, vz)
        return True

    async def switch_to_landed_on_contact(self) -> bool:
        """On the pad by contact, but the autopilot has not declared the landing: its LAND mode
        finishes it on the ground (and disarms), rather than the companion disarming in the air
        by mistake."""
        self.landing_estimate = self.touchdown_estimate()
        self._enter(Phase.LANDED, f"ground contact for {CONTACT_HANDOVER_S:.0f} s, the autopilot has not declared the "
                                  f"landing: LAND finishes it; {self.where_it_came_down(self.landing_estimate)}", "warning")
        try:
            await self.link.hand_over("LAND")
        except Exception as exc:
            log.error("LAND refused on the ground (%s): the autopilot's offboard-loss failsafe will act", exc)
        return True

    # ------------------------------------------------------------------ main loop

    def _telemetry_stale(self) -> bool:
        return self.now() - self.link.telemetry.local_t > TELEMETRY_STALE_S

    async def switch_to_link_lost(self) -> bool:
        self.link_lost_from = self.phase
        self._enter(Phase.LINK_LOST, f"no telemetry for {TELEMETRY_STALE_S:.0f} s in {self.phase.value}; "
                                     f"holding, waiting up to {self.m.link.lost_timeout_s:.0f} s", "warning")
        return True

    async def run_state_link_lost(self) -> None:
        """Keep streaming a hover (it lands if the link is back before the autopilot's failsafe);
        when telemetry returns, go on, resume or fall back as the mission says."""
        link = self.link
        # Decide on what the autopilot says now, not on what it said before the outage.
        if not self._telemetry_stale() and self._status_heard_since(self.ctx.entered_t):
            loss = link.control_loss
            self.ctx.link_back_t = self.ctx.link_back_t or self.now()
            if self.link_lost_from is Phase.TOUCHDOWN and loss is None and link.telemetry.flight_mode == "OFFBOARD":
                await self.switch_to_touchdown("link back, still in OFFBOARD: finishing the touchdown")
                return
            if self.link_lost_from is Phase.TOUCHDOWN and loss is not None and loss.failsafe:
                # (contact, once seen, ends the landing in the guards before this runs)
                if self.now() - self.ctx.link_back_t >= CONTACT_AFTER_OUTAGE_S:
                    t = link.telemetry
                    await self.switch_to_fallback(
                        f"link back in the final descent, no contact seen in {CONTACT_AFTER_OUTAGE_S:.0f} s "
                        f"({self.height_above_pad():.2f} m above the pad by the estimate, "
                        f"{float(t.velocity_ned[2]):+.2f} m/s down)", action="land")
                    return
                return  # (nothing is sent: the autopilot has control)
            if loss is None and link.telemetry.flight_mode == "OFFBOARD":
                await self._resume_after_outage("link back, still in OFFBOARD")
                return
            if loss is not None and not loss.failsafe and self._status_heard_since(loss.t):
                # No failsafe reported with this mode: the pilot's (or the autopilot's) choice stands.
                await self.switch_to_pilot_override()
                return
            if loss is not None and loss.failsafe and self.m.link.after_outage == "resume" and loss.mode == "HOLD":
                link.resume_after_failsafe()
                try:
                    await link.start_offboard(VelocitySetpoint(0.0, 0.0, 0.0, math.degrees(link.telemetry.yaw)))
                except LinkError as exc:
                    await self.switch_to_fallback(f"link back, but offboard refused: {exc}")
                    return
                await self._resume_after_outage(f"link back after the autopilot's {loss.mode} failsafe")
                return
            if loss is not None and loss.failsafe:
                await self.switch_to_fallback(f"link back after the autopilot's {loss.mode} failsafe")
                return
        if self._timed_out(self.m.link.lost_timeout_s):
            await self.switch_to_fallback(f"link lost for {self.m.link.lost_timeout_s:.0f} s")
            return
        await self.send(np.zeros(3), math.degrees(link.telemetry.yaw))  # not sent once control is lost

    async def _resume_after_outage(self, reason: str) -> None:
        if await self.switch_to_center_descend(f"{reason}, resuming"):
            return
        await self.switch_to_retry_climb(f"{reason}; pad not seen")

    async def wait_for_trigger(self) -> bool:
        """Until the mission's trigger fires (nothing is commanded meanwhile); False if it cannot
        be waited on or the companion is asked to stop meanwhile."""
        trigger = trigger_of(self.m.trigger, self.m.pad, self.link)
        if not trigger.waiting_for:
            return True
        try:
            await trigger.open()
        except TriggerError as exc:
            self._enter(Phase.ABORTED, str(exc), "error")
            return False
        self._enter(Phase.WAIT_TRIGGER, trigger.waiting_for)
        try:
            if not await trigger.wait(self.stop_requested):
                self._enter(Phase.ABORTED, "companion asked to stop while waiting for the trigger")
                return False
            return True
        finally:
            trigger.close()

    async def run(self) -> LandingResult:
        self.started_t = self.now()
        await self.link.wait_ready()
        if await self.wait_for_trigger() and await self.switch_to_gps_return():
            await self.tick_loop(1.0 / self.m.link.setpoint_rate_hz)
        return await self.result()

    async def tick_loop(self, period_s: float) -> None:
        """The one tick loop of both landing machines: the guards first (guards(): a foreign
        mode, the ground, a stop request), then the phase's run_state_*; an internal failure
        gives the vehicle the fallback, never silence."""
        while self.phase not in TERMINAL:
            tick = self.now()
            self.context.publish(LandingContext(tick, self.phase.value, self.pad_expected_ned))
            if await self.guards():
                break
            try:
                for part in (self.pipeline, *self.watchers):
                    if part.error is not None:
                        raise RuntimeError(f"perception failed: {part.error}")
                await self.RUNNERS[self.phase]()
            except Exception as exc:
                if self.failure_is_the_control_loss():
                    continue
                log.exception("internal failure in phase %s", self.phase.value)
                await self.switch_to_fallback(f"internal error: {exc}")
                break
            await asyncio.sleep(max(0.0, tick + period_s - self.now()))

    async def guards(self) -> bool:
        """What ends or diverts the landing before any phase runs; True: the landing has ended."""
        if self.phase is not Phase.LINK_LOST and self._telemetry_stale():
            await self.switch_to_link_lost()
        loss = self.link.control_loss
        if loss is not None and not (loss.failsafe or self.phase is Phase.LINK_LOST):
            await self.switch_to_pilot_override()
            return True
        if loss is not None and loss.failsafe and self.phase is not Phase.LINK_LOST:
            if loss.t - self.link.outage_ended_t > FAILSAFE_AFTER_OUTAGE_S:
                # A failsafe with the link up all along (a low battery, a geofence, setpoints lost
                # one way): the autopilot's decision, and it stands.
                await self.switch_to_pilot_override()
                return True
            # Just after a silence too short to count as lost: decide as after an outage.
            await self.switch_to_link_lost()
        # Landing is final: once on the ground, no phase runs again (no retry, no climb).
        on_ground = self.touchdown_evidence()
        if on_ground is not None:
            await self.switch_to_landed(on_ground)
            return True
        return await self.stop_guard()

    async def stop_guard(self) -> bool:
        """The companion asked to stop (SIGTERM): the mission's fallback, and the landing ends."""
        if self.stop_requested is not None and self.stop_requested.is_set():
            await self.switch_to_fallback("companion asked to stop")
            return True
        return False

    def failure_is_the_control_loss(self) -> bool:
        """A failure raised because the pilot took over meanwhile (the link refused a setpoint):
        the next guards() hands over; it is no internal failure."""
        return self.link.control_loss is not None and self.phase is not Phase.LINK_LOST

    async def result(self) -> LandingResult:
        if self._status_tasks:
            await asyncio.wait(list(self._status_tasks), timeout=1.0)
        last = self.transitions[-1] if self.transitions else Transition(self.now(), self.phase, "")
        summary = getattr(self.safety, "summary", None)
        return LandingResult(self.phase, self.reason or last.reason, self.transitions, self.retries, self.holds,
                             self.started_t, self.now(), dict(getattr(self.pipeline, "height_sources", {})),
                             summary() if summary is not None else {},
                             {**getattr(self.pipeline, "counters", {}), **self.latency_figures()}, self.landing_estimate)

    def latency_figures(self) -> dict:
        """Frame -> setpoint latency over the landing (ms): median and p99, and how many frames."""
        lat = np.asarray(self.frame_to_setpoint_s) * 1000
        if lat.size == 0:
            return {}
        return {"frame_to_setpoint_median_ms": round(float(np.median(lat)), 1),
                "frame_to_setpoint_p99_ms": round(float(np.percentile(lat, 99)), 1), "frame_to_setpoint_n": int(lat.size)}
