"""How the link tells the autopilot's offboard-loss failsafe from a pilot's mode: by what the
autopilot reports (HEARTBEAT system_status, its failsafe STATUSTEXT), never by the mode alone.
The handlers are driven directly, as MAVSDK's streams would call them (no simulator)."""

import json
from types import SimpleNamespace

import pytest
from mavsdk.asyncio.plugins.telemetry import FlightMode

from companion.config import LinkConfig
from companion.vehicle.mavsdk_link import MavsdkLink

MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 4, 5


def link_in_offboard() -> MavsdkLink:
    link = MavsdkLink("udpout://127.0.0.1:9", LinkConfig())
    link._in_control = link._offboard_seen = True  # as after start_offboard
    return link


def heartbeat(link, status, component=1):
    link._on_heartbeat(SimpleNamespace(component_id=component, fields_json=json.dumps({"system_status": status})))


@pytest.mark.parametrize("status_first", [False, True])
def test_a_hold_with_the_autopilots_failsafe_status_is_its_failsafe(status_first):
    link = link_in_offboard()
    if status_first:
        heartbeat(link, MAV_STATE_CRITICAL)
    link._on_mode(FlightMode.HOLD)
    if not status_first:
        heartbeat(link, MAV_STATE_CRITICAL)
    assert link.control_loss.mode == "HOLD" and link.control_loss.failsafe and not link.in_control


def test_a_hold_without_it_is_the_pilots():
    link = link_in_offboard()
    link._on_mode(FlightMode.HOLD)
    heartbeat(link, MAV_STATE_ACTIVE)
    heartbeat(link, MAV_STATE_CRITICAL, component=154)  # a gimbal's heartbeat is not the autopilot's
    assert link.control_loss.mode == "HOLD" and not link.control_loss.failsafe
    assert link.heard_status_since(link.control_loss.t)


def test_the_failsafe_statustext_confirms_it_and_a_cleared_one_does_not():
    link = link_in_offboard()
    link._on_mode(FlightMode.HOLD)
    link._on_status_text(SimpleNamespace(text="Failsafe deactivated"))
    assert not link.control_loss.failsafe
    link._on_status_text(SimpleNamespace(text="Failsafe activated: no offboard signal, Hold"))
    assert link.control_loss.failsafe


def test_a_pilots_position_mode_is_never_a_failsafe_even_with_the_status():
    link = link_in_offboard()
    heartbeat(link, MAV_STATE_CRITICAL)
    link._on_mode(FlightMode.POSCTL)
    assert not link.control_loss.failsafe


def test_a_setpoint_racing_the_pilots_mode_change_is_not_sent_and_not_a_failure():
    """The mode change arrives on MAVSDK's thread while a setpoint is on its way: the release
    destroys the offboard plugin under it. The setpoint is dropped quietly (the landing then sees
    the pilot's mode), where an error raised here had turned the pilot's HOLD into a fallback."""
    import asyncio

    from companion.control.centering import VelocitySetpoint

    link = link_in_offboard()

    class OffboardDestroyedUnderTheCall:
        def __init__(self):
            self.destroyed = False

        async def set_velocity_ned(self, _):
            link._on_mode(FlightMode.HOLD)  # heard meanwhile: releases and destroys
            raise RuntimeError("Offboard has been destroyed")

        def destroy(self):
            self.destroyed = True

        def set_velocity_ned_now(self, _):
            pass

    link._offboard = off = OffboardDestroyedUnderTheCall()
    assert asyncio.run(link.send(VelocitySetpoint(0.0, 0.0, 0.0, 0.0))) is False
    assert off.destroyed and not link.in_control and link.control_loss.mode == "HOLD"
    assert link.setpoints_sent == 0

    link2 = link_in_offboard()  # the same error while still in control is a real failure
    link2._offboard = SimpleNamespace(set_velocity_ned=_raises)
    with pytest.raises(RuntimeError):
        asyncio.run(link2.send(VelocitySetpoint(0.0, 0.0, 0.0, 0.0)))


async def _raises(_):
    raise RuntimeError("Offboard has been destroyed")
