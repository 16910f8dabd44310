"""Transition logic of the landing state machine, against a kinematic test double of the link
and a scripted perception pipeline (the real link and camera are exercised in test_landing_sim)."""

import asyncio
import math
import time

import numpy as np
import pytest

from companion.config import LoadedMission
from companion.errors import LinkError
from companion.estimation.target import TargetEstimate
from companion.estimation.vehicle_state import StateHistory
from companion.geometry import ned_to_geodetic
from companion.landing.phases import LandingStateMachine, Phase
from companion.vehicle.mavsdk_link import ControlLoss, Telemetry

REF = (47.397742, 8.545594, 488.0)


class FakeLink:
    """Integrates velocity setpoints into a position; records every command."""

    def __init__(self, start_ned=(0.0, 0.0, -10.0), armed=True, refuse_offboard=False):
        self.telemetry = Telemetry(flight_mode="HOLD", armed=armed, landed_state="IN_AIR" if armed else "ON_GROUND",
                                   latitude_deg=REF[0], longitude_deg=REF[1], relative_altitude_m=-start_ned[2],
                                   absolute_altitude_m=REF[2] - start_ned[2], connected=True, yaw=0.0)
        self.pos = np.array(start_ned, float)
        self.history = StateHistory()
        self.control_loss = None
        self.refuse_offboard = refuse_offboard
        self.sent, self.handovers, self.texts = [], [], []
        self.offboard = False
        self.outage_until = None
        self.outage_ended_t = -math.inf
        self.on_outage_end = None  # what happened meanwhile, as the test scripts it
        self.offboard_starts = 0
        self._t = time.monotonic()
        self._publish()

    def _publish(self):
        now = time.monotonic()
        self.telemetry.position_ned = tuple(self.pos)
        lat, lon, alt = ned_to_geodetic(self.pos, REF)
        self.telemetry.latitude_deg, self.telemetry.longitude_deg = lat, lon
        self.telemetry.absolute_altitude_m, self.telemetry.relative_altitude_m = alt, -self.pos[2]
        self.telemetry.velocity_ned = (0.0, 0.0, 0.0)
        self.telemetry.local_t = now
        t = self.telemetry
        t.mode_t = t.armed_t = t.landed_t = now  # heartbeat and landed state heard with the position
        self.history.add_position(now, self.pos)
        self.history.add_attitude(now, 0.0, 0.0, 0.0)

    async def wait_ready(self):
        return None

    async def start_offboard(self, first):
        if self.refuse_offboard:
            raise LinkError("autopilot refused OFFBOARD: DENIED")
        self.offboard = True
        self.offboard_starts += 1
        self.telemetry.flight_mode = "OFFBOARD"

    async def send(self, sp):
        now = time.monotonic()
        if self.outage_until is not None:
            if now < self.outage_until:
                return True  # sent into a dead link: nothing arrives, nothing is heard
            # The link is back: the autopilot's offboard-loss failsafe switched to HOLD meanwhile.
            self.outage_until = None
            self.outage_ended_t = now
            self.offboard = False
            self.telemetry.flight_mode = "HOLD"
            self.control_loss = ControlLoss(now, "HOLD", "autopilot failsafe during a link outage", failsafe=True)
            if self.on_outage_end is not None:
                self.on_outage_end(self)
            self._publish()
            return False
        if self.control_loss is not None or not self.offboard:
            self._publish()  # telemetry keeps coming while the companion is not in control
            return False
        dt, self._t = now - self._t, now
        self.pos += np.array([sp.north_m_s, sp.east_m_s, sp.down_m_s]) * min(dt, 0.1)
        self.telemetry.yaw = math.radians(sp.yaw_deg)  # turns at once
        if self.pos[2] >= 0:
            self.pos[2] = 0.0
            self.telemetry.landed_state = "ON_GROUND"
        self._publish()
        self.sent.append((now, sp))
        return True

    def resume_after_failsafe(self):
        if self.control_loss is not None and self.control_loss.failsafe:
            self.control_loss = None

    async def hand_over(self, mode):
        self.handovers.append(mode)
        self.offboard = False

    async def release(self):
        self.offboard = False

    async def disarm(self):
        self.telemetry.armed = False

    async def status_text(self, text, severity="info"):
        self.texts.append(text)


class ScriptedPipeline:
    """A pad estimate that the test switches on and off; heading_from_height: the pad's heading
    is known only below this height (the pattern pad's triangle), given the link to ask."""

    def __init__(self, pad_ned=(0.0, 0.0, 0.0), heading=0.0, heading_from_height=None, link=None):
        self.pad = np.array(pad_ned, float)
        self.visible = True
        self.detections = 0
        self.error = None
        self._est = None
        self.heading = heading
        self.heading_from_height = heading_from_height
        self.link = link

    @property
    def estimate(self):
        if self.visible:
            self.detections += 1
            now = time.monotonic()
            known = self.heading_from_height is None or -self.link.pos[2] < self.heading_from_height
            self._est = TargetEstimate(self.pad.copy(), np.zeros(2), self.heading if known else 0.0, np.eye(5) * 1e-4, now, now,
                                       self.detections, known)
        return self._est

    @property
    def last_detection_t(self) -> float:
        """Every scripted measurement is a detection (none is followed)."""
        return self._est.last_measurement_t if self._est is not None else -math.inf


def mission(demo, **changes) -> LoadedMission:
    m = demo.mission
    pad = m.pad.model_copy(update={"latitude_deg": REF[0], "longitude_deg": REF[1], "heading_deg": 0.0})
    updates = {"pad": pad}
    for section, values in changes.items():
        updates[section] = values if isinstance(values, str) else getattr(m, section).model_copy(update=values)
    return demo.model_copy(update={"mission": m.model_copy(update=updates)})


def run(machine):
    return asyncio.run(asyncio.wait_for(machine.run(), 30.0))


def phases(result):
    return [t.phase for t in result.transitions]


def test_a_vehicle_on_the_ground_is_never_commanded(demo_mission):
    link = FakeLink(armed=False)
    result = run(LandingStateMachine(mission(demo_mission), link, ScriptedPipeline()))
    assert result.outcome is Phase.ABORTED and not link.offboard and not link.sent and not link.handovers


def test_refused_offboard_aborts_without_commands(demo_mission):
    link = FakeLink(refuse_offboard=True)
    result = run(LandingStateMachine(mission(demo_mission), link, ScriptedPipeline()))
    assert result.outcome is Phase.ABORTED and "refused OFFBOARD" in result.reason and not link.sent


@pytest.mark.sim  # a whole landing in real time against the kinematic double
def test_pad_seen_throughout_lands(demo_mission):
    link = FakeLink(start_ned=(0.0, 0.0, -5.0))
    m = mission(demo_mission, approach={"altitude_m": 5.0}, descent={"min_speed_m_s": 1.0, "speed_gain_per_s": 1.0})
    result = run(LandingStateMachine(m, link, ScriptedPipeline()))
    assert result.outcome is Phase.LANDED
    assert phases(result)[:4] == [Phase.GPS_RETURN, Phase.ACQUIRE, Phase.ALIGN_YAW, Phase.CENTER_DESCEND]
    assert not link.telemetry.armed
    assert any(t.startswith("PL landed") for t in link.texts)


@pytest.mark.sim  # a whole landing in real time against the kinematic double
def test_an_unseen_heading_is_searched_by_descending_then_aligned(demo_mission):
    link = FakeLink(start_ned=(0.0, 0.0, -8.0))
    pipe = ScriptedPipeline(heading=math.radians(40.0), heading_from_height=5.0, link=link)
    m = mission(demo_mission, approach={"altitude_m": 8.0}, descent={"min_speed_m_s": 1.0, "speed_gain_per_s": 1.0},
                alignment={"heading_search_min_height_m": 3.0})
    machine = LandingStateMachine(m, link, pipe)
    heights = {}
    machine.on_transition = lambda phase, reason: heights.setdefault(phase, -link.pos[2])
    result = run(machine)
    assert result.outcome is Phase.LANDED
    assert phases(result)[:4] == [Phase.GPS_RETURN, Phase.ACQUIRE, Phase.ALIGN_YAW, Phase.CENTER_DESCEND]
    # Aligned below the height where the heading shows, not below the search's floor.
    assert 3.0 - 0.2 < heights[Phase.CENTER_DESCEND] < 5.0
    # Until the heading was known the vehicle held the mission's heading, then turned to the pad's.
    yaws = [sp.yaw_deg for _, sp in link.sent]
    assert yaws[0] == pytest.approx(0.0) and yaws[-1] == pytest.approx(40.0)


@pytest.mark.sim  # a whole landing in real time against the kinematic double
def test_target_lost_retries_then_falls_back(demo_mission):
    link = FakeLink(start_ned=(0.0, 0.0, -5.0))
    pipe = ScriptedPipeline()
    m = mission(demo_mission, approach={"altitude_m": 5.0}, retry={"max_retries": 1, "climb_to_height_m": 5.5},
                descent={"target_lost_timeout_s": 0.3}, acquisition={"timeout_s": 0.5}, fallback="rtl")
    machine = LandingStateMachine(m, link, pipe)

    def on_transition(phase, reason):
        if phase is Phase.CENTER_DESCEND:
            pipe.visible = False  # lost as soon as the descent starts, every time

    machine.on_transition = on_transition
    result = run(machine)
    seq = phases(result)
    assert seq.count(Phase.RETRY_CLIMB) == 1
    assert seq[-1] is Phase.FALLBACK and result.retries == 1
    assert link.handovers == ["RETURN_TO_LAUNCH"]


def test_pilot_takeover_ends_commanding(demo_mission):
    link = FakeLink(start_ned=(0.0, 0.0, -5.0))
    m = mission(demo_mission, approach={"altitude_m": 5.0})
    machine = LandingStateMachine(m, link, ScriptedPipeline())

    def on_transition(phase, reason):
        if phase is Phase.CENTER_DESCEND:
            link.control_loss = ControlLoss(time.monotonic(), "POSCTL", "pilot")

    machine.on_transition = on_transition
    result = run(machine)
    assert result.outcome is Phase.PILOT_OVERRIDE
    assert not link.handovers
    loss_t = link.control_loss.t
    assert not [s for t, s in link.sent if t > loss_t]


@pytest.mark.parametrize("mode", ["LAND", "HOLD"])
def test_an_autopilot_failsafe_with_the_link_up_ends_the_companions_control(demo_mission, mode):
    # A low battery's LAND (or a HOLD the companion's lost setpoints caused), no outage heard:
    # the autopilot's decision stands; the companion neither commands nor waits to resume.
    link = FakeLink(start_ned=(0.0, 0.0, -5.0))
    m = mission(demo_mission, approach={"altitude_m": 5.0}, link={"after_outage": "resume"})
    machine = LandingStateMachine(m, link, ScriptedPipeline())

    def on_transition(phase, reason):
        if phase is Phase.CENTER_DESCEND:
            link.telemetry.flight_mode = mode
            link.control_loss = ControlLoss(time.monotonic(), mode, "autopilot failsafe", failsafe=True)

    machine.on_transition = on_transition
    result = run(machine)
    assert result.outcome is Phase.PILOT_OVERRIDE and "failsafe" in result.reason
    assert not link.handovers and not link.offboard_starts > 1
    assert not [s for t, s in link.sent if t > link.control_loss.t]


def test_internal_failure_hands_the_vehicle_to_the_fallback(demo_mission):
    link = FakeLink(start_ned=(0.0, 0.0, -5.0))
    pipe = ScriptedPipeline()
    m = mission(demo_mission, approach={"altitude_m": 5.0}, fallback="hold")
    machine = LandingStateMachine(m, link, pipe)

    def on_transition(phase, reason):
        if phase is Phase.ALIGN_YAW:
            pipe.error = RuntimeError("camera unplugged")

    machine.on_transition = on_transition
    result = run(machine)
    assert result.outcome is Phase.FALLBACK and "camera unplugged" in result.reason
    assert link.handovers == ["HOLD"]


def test_pad_position_not_reached_in_time_falls_back(demo_mission):
    link = FakeLink(start_ned=(-400.0, 0.0, -5.0))
    m = mission(demo_mission, approach={"altitude_m": 5.0, "timeout_s": 0.5})
    result = run(LandingStateMachine(m, link, ScriptedPipeline()))
    assert result.outcome is Phase.FALLBACK and "not reached" in result.reason
    assert link.handovers == ["LAND"]


def test_pad_never_found_falls_back_after_the_search(demo_mission):
    link = FakeLink(start_ned=(0.0, 0.0, -5.0))
    pipe = ScriptedPipeline()
    pipe.visible = False
    m = mission(demo_mission, approach={"altitude_m": 5.0}, acquisition={"timeout_s": 1.0})
    result = run(LandingStateMachine(m, link, pipe))
    assert phases(result) == [Phase.GPS_RETURN, Phase.ACQUIRE, Phase.FALLBACK]
    assert "not found" in result.reason
    assert math.isclose(link.sent[-1][1].down_m_s, 0.0, abs_tol=1e-9)


class VerdictScript:
    """A safety checker that answers whatever the test sets, and counts the questions."""

    def __init__(self):
        from companion.safety.checker import SafetyVerdict

        self.verdict = SafetyVerdict(True)
        self.asked = 0

    def assess(self, now, height):
        self.asked += 1
        return self.verdict


def test_a_safety_hold_that_times_out_never_lands_on_the_obstacle(demo_mission):
    from companion.safety.checker import SafetyVerdict

    link = FakeLink(start_ned=(0.0, 0.0, -6.0))
    safety = VerdictScript()
    m = mission(demo_mission, approach={"altitude_m": 6.0}, safety={"hold_timeout_s": 0.5, "safe_height_m": 4.0},
                fallback="land")
    machine = LandingStateMachine(m, link, ScriptedPipeline(), safety)

    def on_transition(phase, reason):
        if phase is Phase.CENTER_DESCEND:
            safety.verdict = SafetyVerdict(False, "person #1 on the pad", cause="obstacle")

    machine.on_transition = on_transition
    result = run(machine)
    assert phases(result)[-2:] == [Phase.SAFETY_HOLD, Phase.FALLBACK]
    assert "not landing on it" in result.transitions[-1].reason
    assert link.handovers == ["HOLD"]  # the mission's fallback is LAND: not onto the person
    assert any("person #1" in t for t in link.texts)


def test_a_safety_abort_goes_where_the_mission_says(demo_mission):
    from companion.safety.checker import SafetyVerdict

    link = FakeLink(start_ned=(0.0, 0.0, -6.0))
    safety = VerdictScript()
    safety.verdict = SafetyVerdict(False, "pad occluded (12% of it covered)", cause="occlusion")
    m = mission(demo_mission, approach={"altitude_m": 6.0}, safety={"hold_timeout_s": 0.5, "abort_to": "rtl"})
    result = run(LandingStateMachine(m, link, ScriptedPipeline(), safety))
    assert result.outcome is Phase.FALLBACK and link.handovers == ["RETURN_TO_LAUNCH"]


@pytest.mark.sim  # a whole landing in real time against the kinematic double
def test_the_safety_hold_climbs_to_the_safe_height(demo_mission):
    from companion.safety.checker import SafetyVerdict

    link = FakeLink(start_ned=(0.0, 0.0, -3.0))
    safety = VerdictScript()
    m = mission(demo_mission, approach={"altitude_m": 3.0}, safety={"hold_timeout_s": 3.0, "safe_height_m": 4.0})
    machine = LandingStateMachine(m, link, ScriptedPipeline(), safety)

    def on_transition(phase, reason):
        if phase is Phase.CENTER_DESCEND and not machine.holds:
            safety.verdict = SafetyVerdict(False, "box", cause="occlusion")
        if phase is Phase.FALLBACK:
            assert -link.pos[2] > 3.8  # climbed from below 3 m to 4 m before the abort

    machine.on_transition = on_transition
    result = run(machine)
    assert Phase.SAFETY_HOLD in phases(result) and result.outcome is Phase.FALLBACK


def test_no_recent_evidence_pauses_the_descent_without_a_hold(demo_mission):
    from companion.safety.checker import SafetyVerdict

    link = FakeLink(start_ned=(0.0, 0.0, -4.0))
    safety = VerdictScript()
    safety.verdict = SafetyVerdict(False, "no recent view of the pad", blocked=False, cause="no_evidence")
    m = mission(demo_mission, approach={"altitude_m": 4.0}, descent={"timeout_s": 1.0}, retry={"max_retries": 0})
    result = run(LandingStateMachine(m, link, ScriptedPipeline(), safety))
    assert Phase.SAFETY_HOLD not in phases(result)
    assert result.outcome is Phase.FALLBACK  # the descent phase timed out, never having descended
    descending = [sp for t, sp in link.sent if sp.down_m_s > 0.01]
    assert not descending and -link.pos[2] > 3.9


@pytest.mark.sim  # a whole landing in real time against the kinematic double
def test_something_seen_during_touchdown_climbs_out(demo_mission):
    from companion.safety.checker import SafetyVerdict

    link = FakeLink(start_ned=(0.0, 0.0, -3.0))
    safety = VerdictScript()
    m = mission(demo_mission, approach={"altitude_m": 3.0}, safety={"hold_timeout_s": 0.3},
                descent={"min_speed_m_s": 1.0, "speed_gain_per_s": 1.0})
    machine = LandingStateMachine(m, link, ScriptedPipeline(), safety)

    def on_transition(phase, reason):
        if phase is Phase.TOUCHDOWN:
            safety.verdict = SafetyVerdict(False, "dog #4 on the pad", cause="obstacle")

    machine.on_transition = on_transition
    result = run(machine)
    assert phases(result)[-3:] == [Phase.TOUCHDOWN, Phase.SAFETY_HOLD, Phase.FALLBACK]
    assert link.telemetry.armed  # never touched down


@pytest.mark.sim  # two whole landings in real time against the kinematic double
@pytest.mark.parametrize("detected", [True, False])
def test_a_push_in_the_final_descent_pauses_it_only_when_the_detector_sees_it(demo_mission, detected):
    # Below the detector's floor the pad's pose is followed (by its print's image motion): that
    # steers the final descent but does not pause it (a pause there is a hover a few decimetres
    # up, which PX4's loop circled the pad in instead of settling).
    class Pipeline(ScriptedPipeline):
        @property
        def last_detection_t(self):
            return ScriptedPipeline.last_detection_t.fget(self) if detected else -math.inf

    link = FakeLink(start_ned=(0.0, 0.0, -3.0))
    pipeline = Pipeline()
    m = mission(demo_mission, approach={"altitude_m": 3.0}, descent={"min_speed_m_s": 1.0, "speed_gain_per_s": 1.0})
    machine = LandingStateMachine(m, link, pipeline)
    committed = []

    def on_transition(phase, reason):
        committed.append(time.monotonic())
        if phase is Phase.TOUCHDOWN:
            pipeline.pad[1] += 0.25  # pushed a quarter metre off the pad, as seen

    machine.on_transition = on_transition
    result = run(machine)
    assert result.outcome is Phase.LANDED and phases(result)[-2:] == [Phase.TOUCHDOWN, Phase.LANDED]
    paused = [sp for t, sp in link.sent if committed[-2] < t < committed[-1] and sp.down_m_s == 0.0]
    assert bool(paused) is detected, paused[:3]


@pytest.mark.sim  # a whole landing in real time against the kinematic double
@pytest.mark.parametrize("after_outage", ["resume", "fallback"])
def test_after_a_link_outage_the_landing_resumes_or_falls_back(demo_mission, after_outage):
    link = FakeLink(start_ned=(0.0, 0.0, -4.0))
    m = mission(demo_mission, approach={"altitude_m": 4.0}, link={"after_outage": after_outage},
                descent={"min_speed_m_s": 1.0, "speed_gain_per_s": 1.0}, fallback="hold")
    machine = LandingStateMachine(m, link, ScriptedPipeline())

    def on_transition(phase, reason):
        if phase is Phase.CENTER_DESCEND and link.outage_until is None and Phase.LINK_LOST not in phases(machine):
            link.outage_until = time.monotonic() + 1.6

    machine.on_transition = on_transition
    result = run(machine)
    seq = phases(result)
    assert Phase.LINK_LOST in seq
    if after_outage == "resume":
        assert result.outcome is Phase.LANDED and seq[seq.index(Phase.LINK_LOST) + 1] is Phase.CENTER_DESCEND
        assert link.handovers == []
    else:
        assert result.outcome is Phase.FALLBACK and link.handovers == ["HOLD"]


@pytest.mark.sim  # a whole landing in real time against the kinematic double
def test_a_pilot_mode_seen_after_an_outage_is_never_resumed_over(demo_mission):
    link = FakeLink(start_ned=(0.0, 0.0, -4.0))
    m = mission(demo_mission, approach={"altitude_m": 4.0}, link={"after_outage": "resume"})
    machine = LandingStateMachine(m, link, ScriptedPipeline())
    original = link.send

    async def send(sp):
        ok = await original(sp)
        if link.control_loss is not None and link.control_loss.failsafe:
            link.control_loss = ControlLoss(time.monotonic(), "POSCTL", "pilot")  # the pilot took over meanwhile
        return ok

    link.send = send

    def on_transition(phase, reason):
        if phase is Phase.CENTER_DESCEND and link.outage_until is None and Phase.LINK_LOST not in phases(machine):
            link.outage_until = time.monotonic() + 1.6

    machine.on_transition = on_transition
    result = run(machine)
    assert result.outcome is Phase.PILOT_OVERRIDE and link.handovers == []


@pytest.mark.sim  # a whole landing in real time against the kinematic double
def test_an_internal_failure_after_the_pilots_mode_commands_nothing_over_it(demo_mission):
    """A failure on the companion's side once the pilot has taken the vehicle (here a setpoint
    that raises, as when the offboard plugin is torn down under it) ends in pilot_override: the
    mission's fallback is not commanded over the pilot's mode."""
    link = FakeLink(start_ned=(0.0, 0.0, -4.0))
    m = mission(demo_mission, approach={"altitude_m": 4.0}, link={"after_outage": "resume"})
    machine = LandingStateMachine(m, link, ScriptedPipeline())
    original = link.send

    async def send(sp):
        if link.outage_until is not None and time.monotonic() > link.outage_until:
            link.control_loss = ControlLoss(time.monotonic(), "HOLD", "pilot")
            raise RuntimeError("Offboard has been destroyed")
        return await original(sp)

    link.send = send
    outage_in(machine, link, Phase.CENTER_DESCEND, 1.6)
    result = run(machine)
    assert result.outcome is Phase.PILOT_OVERRIDE and link.handovers == []


def resuming_after_outages(demo_mission):
    """A landing from 4 m, descending fast, that resumes after an outage: (link, pipeline, machine)."""
    link, pipe = FakeLink(start_ned=(0.0, 0.0, -4.0)), ScriptedPipeline()
    m = mission(demo_mission, approach={"altitude_m": 4.0}, link={"after_outage": "resume"},
                descent={"min_speed_m_s": 1.0, "speed_gain_per_s": 1.0})
    return link, pipe, LandingStateMachine(m, link, pipe)


def outage_in(machine, link, phase, seconds):
    def on_transition(p, reason):
        if p is phase and link.outage_until is None and Phase.LINK_LOST not in phases(machine):
            link.outage_until = time.monotonic() + seconds

    machine.on_transition = on_transition


@pytest.mark.sim  # a whole landing in real time against the kinematic double
@pytest.mark.parametrize("disarmed", [False, True])
def test_a_touchdown_during_an_outage_is_final(demo_mission, disarmed):
    link, pipe, machine = resuming_after_outages(demo_mission)

    def landed_meanwhile(link):
        # The last setpoint carried it down; the autopilot landed it (and auto-disarmed, or not).
        link.pos[2] = 0.0
        link.telemetry.landed_state = "ON_GROUND"
        link.telemetry.armed = not disarmed
        pipe.visible = False  # on the ground the camera no longer sees the pad

    link.on_outage_end = landed_meanwhile
    outage_in(machine, link, Phase.TOUCHDOWN, 1.6)
    result = run(machine)
    seq = phases(result)
    assert seq[-3:] == [Phase.TOUCHDOWN, Phase.LINK_LOST, Phase.LANDED]
    assert Phase.RETRY_CLIMB not in seq and link.offboard_starts == 1  # no OFFBOARD again, no climb
    assert link.handovers == [] and not link.telemetry.armed
    assert "from the pad centre by the companion's estimate" in result.transitions[-1].reason


@pytest.mark.sim  # a whole landing in real time against the kinematic double
def test_an_outage_in_the_final_descent_is_never_resumed_into_a_climb(demo_mission):
    """The link comes back in the autopilot's failsafe HOLD with the vehicle hovering centimetres
    up, no contact in its state and the pad out of view: resuming would climb to find the pad
    (a retry on PX4-like runs); the autopilot's LAND finishes the landing in place instead."""
    link, pipe, machine = resuming_after_outages(demo_mission)

    def hovering_in_hold(link):
        link.pos[2] = -0.3  # held where the failsafe caught it (the fake link holds its height)
        link.control_loss = ControlLoss(time.monotonic(), "HOLD", "failsafe", failsafe=True)
        pipe.visible = False

    link.on_outage_end = hovering_in_hold
    outage_in(machine, link, Phase.TOUCHDOWN, 1.6)
    result = run(machine)
    seq = phases(result)
    assert seq[-3:] == [Phase.TOUCHDOWN, Phase.LINK_LOST, Phase.FALLBACK], seq
    assert "final descent" in result.transitions[-1].reason
    assert link.offboard_starts == 1 and link.handovers == ["LAND"]  # no OFFBOARD again, no climb


@pytest.mark.sim  # a whole landing in real time against the kinematic double
@pytest.mark.parametrize("failsafe", [False, True])
def test_only_a_confirmed_failsafe_is_resumed_after_an_outage(demo_mission, failsafe):
    link, _pipe, machine = resuming_after_outages(demo_mission)

    def hold_meanwhile(link):
        # HOLD in both cases; only the autopilot's failsafe report tells the two apart.
        link.control_loss = ControlLoss(time.monotonic(), "HOLD", "mode changed by pilot or autopilot", failsafe=failsafe)

    link.on_outage_end = hold_meanwhile
    outage_in(machine, link, Phase.CENTER_DESCEND, 1.6)
    result = run(machine)
    if failsafe:
        assert result.outcome is Phase.LANDED and link.offboard_starts == 2
    else:
        assert result.outcome is Phase.PILOT_OVERRIDE and link.offboard_starts == 1
        assert link.handovers == [] and link.telemetry.flight_mode == "HOLD"


@pytest.mark.sim  # a whole landing in real time against the kinematic double
@pytest.mark.parametrize("nis", [2.0, 60.0])
def test_the_landing_error_is_labelled_as_the_estimate_and_flagged_when_inconsistent(demo_mission, nis):
    import dataclasses

    class Pipeline(ScriptedPipeline):
        @property
        def estimate(self):
            est = ScriptedPipeline.estimate.fget(self)
            return dataclasses.replace(est, consistency_nis=nis)  # measurements agreeing, or the GPS wandering

    link = FakeLink(start_ned=(0.0, 0.0, -3.0))
    m = mission(demo_mission, approach={"altitude_m": 3.0}, descent={"min_speed_m_s": 1.0, "speed_gain_per_s": 1.0})
    result = run(LandingStateMachine(m, link, Pipeline()))
    le = result.landing_estimate
    assert result.outcome is Phase.LANDED and "not the truth" in le["basis"] and le["error_m"] < 0.05
    assert le["trusted"] is (nis < 9)
    assert ("not to be trusted" in result.transitions[-1].reason) is (nis >= 9)


@pytest.mark.sim  # a whole landing in real time against the kinematic double
def test_the_landing_error_is_where_it_came_down_not_where_the_position_wandered_to_on_the_ground(demo_mission):
    """PX4 SIH: on the ground its position wandered decimetres (and its vertical speed read up to
    0.3 m/s) in the 2-3 s before its land detector declared the landing; the companion reported
    "23-33 cm by its estimate" for landings 5-12 cm off. Where it came down is taken as it came
    within 0.1 m of the pad."""
    class Link(FakeLink):
        ground_t = None

        def _publish(self):
            now = time.monotonic()
            if self.pos[2] >= 0 and self.ground_t is None:
                self.ground_t = now
            declared = self.ground_t is not None and now - self.ground_t > 2.0
            if self.ground_t is not None:
                self.pos[1] = 0.1 * (now - self.ground_t)  # the estimate wanders east, 10 cm/s
            super()._publish()
            if self.ground_t is not None:
                self.telemetry.velocity_ned = (0.0, 0.1, -0.3)  # and "climbs": no stall is seen
                self.telemetry.landed_state = "ON_GROUND" if declared else "IN_AIR"

    link = Link(start_ned=(0.0, 0.0, -3.0))
    m = mission(demo_mission, approach={"altitude_m": 3.0}, descent={"min_speed_m_s": 1.0, "speed_gain_per_s": 1.0})
    result = run(LandingStateMachine(m, link, ScriptedPipeline()))
    assert result.outcome is Phase.LANDED
    assert "the autopilot reports the vehicle on the ground" in result.reason
    assert link.pos[1] > 0.15  # it did wander before the declaration
    assert "; 0 cm from the pad centre by the companion's estimate" in result.reason, result.reason
