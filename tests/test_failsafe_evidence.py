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
