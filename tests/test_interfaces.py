"""The small interfaces the landing talks through (vehicle link, pad and obstacle detectors,
triggers, safety) are met by the real implementations, and the state machine's per-tick
context is what perception and safety read."""

import asyncio
from types import SimpleNamespace

import numpy as np

from companion.config import LinkConfig, TriggerConfig
from companion.context import ContextBoard, LandingContext
from companion.landing.triggers import CommandTrigger, LandingTrigger, NowTrigger, RtlTrigger, TriggerError, trigger_of
from companion.perception.onnx_models import ObstacleDetector
from companion.perception.pad import PadDetector
from companion.vehicle.link import VehicleLink
from companion.vehicle.mavsdk_link import MavsdkLink


def test_the_mavsdk_link_is_a_vehicle_link():
    assert isinstance(MavsdkLink("udpout://127.0.0.1:14540", LinkConfig()), VehicleLink)
    assert not isinstance(SimpleNamespace(url="x", telemetry=None), VehicleLink)


def test_the_shipped_detectors_meet_their_interfaces(demo_mission):
    from companion.daemon import make_obstacle_detector, make_pad_detector

    assert isinstance(make_obstacle_detector(demo_mission), ObstacleDetector)
    pad = make_pad_detector(demo_mission)
    assert callable(getattr(pad, "detect", None)) and PadDetector.detect.__name__ == "detect"


def test_each_trigger_is_the_one_the_mission_names(demo_mission):
    pad = demo_mission.mission.pad
    link = SimpleNamespace(url="udpin://0.0.0.0:14540", telemetry=SimpleNamespace())
    triggers = {when: trigger_of(TriggerConfig(when=when), pad, link) for when in ("now", "rtl", "command")}
    assert {k: type(t) for k, t in triggers.items()} == {"now": NowTrigger, "rtl": RtlTrigger, "command": CommandTrigger}
    for t in triggers.values():
        assert all(hasattr(t, name) for name in ("waiting_for", "open", "wait", "close"))
    assert triggers["now"].waiting_for == "" and "RTL" in triggers["rtl"].waiting_for
    assert LandingTrigger  # the protocol itself is importable from one place

    # A command trigger with nowhere to listen (PX4: one client per port) says so, before waiting.
    trigger = trigger_of(TriggerConfig(when="command"), pad, link)
    try:
        asyncio.run(trigger.open())
    except TriggerError as exc:
        assert "trigger.command_url" in str(exc)
    else:
        raise AssertionError("no TriggerError")


def test_an_rtl_trigger_fires_only_when_returning_near_the_pad(demo_mission):
    pad = demo_mission.mission.pad
    telemetry = SimpleNamespace(flight_mode="HOLD", armed=True, latitude_deg=pad.latitude_deg,
                                longitude_deg=pad.longitude_deg, absolute_altitude_m=500.0)
    trigger = RtlTrigger(TriggerConfig(when="rtl", within_m=60), pad, SimpleNamespace(telemetry=telemetry))

    async def wait_briefly():
        try:
            return await asyncio.wait_for(trigger.wait(None), 0.3)
        except TimeoutError:
            return None

    assert asyncio.run(wait_briefly()) is None  # not returning: it keeps waiting
    telemetry.flight_mode = "RETURN_TO_LAUNCH"
    assert asyncio.run(wait_briefly()) is True
    stop = asyncio.Event()
    stop.set()
    telemetry.flight_mode = "HOLD"
    assert asyncio.run(trigger.wait(stop)) is False


def test_the_context_board_gives_the_latest_snapshot():
    board = ContextBoard()
    assert board.latest.phase == "" and board.latest.pad_expected_ned is None
    board.publish(LandingContext(1.0, "center_descend", np.array([1.0, 2.0, 0.0])))
    board.publish(LandingContext(1.02, "touchdown", np.array([1.0, 2.0, 0.0])))
    assert board.latest.phase == "touchdown" and board.latest.t == 1.02
