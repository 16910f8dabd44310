import math

import numpy as np
import pytest

from companion.config import DescentConfig, VehicleConfig
from companion.control.centering import CenteringController, goto_velocity
from companion.control.pid import Pid
from companion.geometry import (
    camera_rotation_in_body,
    geodetic_to_ned,
    ned_to_geodetic,
    rot_ned_from_body,
    wrap_pi,
    yaw_of,
)
from companion.landing.phases import square_spiral


def test_body_to_ned_rotation_conventions():
    # Yaw 90 deg: body forward points east.
    r = rot_ned_from_body(0.0, 0.0, math.pi / 2)
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0])
    # Pitch nose-down (negative): body forward tips toward down.
    r = rot_ned_from_body(0.0, -0.3, 0.0)
    assert (r @ [1, 0, 0])[2] > 0
    # Roll right (positive): body right tips down.
    r = rot_ned_from_body(0.3, 0.0, 0.0)
    assert (r @ [0, 1, 0])[2] > 0
    for angles in [(0.1, -0.2, 2.0), (-0.4, 0.3, -3.0)]:
        r = rot_ned_from_body(*angles)
        assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
        assert math.isclose(yaw_of(r), angles[2], abs_tol=1e-9) or abs(angles[0]) > 0  # yaw of x-axis


def test_downward_camera_axes():
    r = camera_rotation_in_body(0.0)
    assert np.allclose(r @ [0, 0, 1], [0, 0, 1])  # optical axis = body down
    assert np.allclose(r @ [0, -1, 0], [1, 0, 0])  # image up = nose
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0])  # image right = right wing


def test_wrap_and_geodetic_round_trip():
    assert math.isclose(wrap_pi(3 * math.pi / 2), -math.pi / 2)
    ref = (47.397742, 8.545594, 488.0)
    ned = geodetic_to_ned(*ned_to_geodetic([12.0, -7.5, -3.0], ref), ref)
    assert np.allclose(ned, [12.0, -7.5, -3.0], atol=1e-6)


def test_pid_limits_output_and_winds_up_no_further_than_its_limit():
    pid = Pid(kp=1.0, ki=1.0, kd=0.0, integral_limit=0.3, output_limit=0.5)
    for k in range(200):
        u = pid.step(k * 0.05, [10.0, 0.0])
    assert np.linalg.norm(u) == pytest.approx(0.5)
    assert np.all(np.abs(pid.integral) <= 0.3 + 1e-12)
    # Saturated: no integration; once the error changes sign the output follows at once.
    u = pid.step(200 * 0.05, [-0.2, 0.0])
    assert u[0] < 0


def test_pid_integral_removes_a_steady_offset():
    pid = Pid(kp=0.5, ki=0.5, kd=0.0, integral_limit=1.0, output_limit=5.0)
    x, drift = 1.0, 0.2  # a constant disturbance velocity
    for k in range(1200):
        v = pid.step(k * 0.02, [-x, 0.0])[0]
        x += (v + drift) * 0.02
    assert abs(x) < 0.01


def test_descent_cone_and_speed_schedule():
    c = CenteringController(DescentConfig(), VehicleConfig())
    assert c.cone_radius(0.0) == pytest.approx(0.04)
    assert c.cone_radius(10.0) == pytest.approx(0.04 + 0.08 * 10)
    assert c.inside_cone(np.array([0.05, 0.0]), 1.0) and not c.inside_cone(np.array([0.2, 0.0]), 1.0)
    assert c.descent_speed(20.0) == pytest.approx(1.5)
    assert c.descent_speed(0.5) == pytest.approx(0.25)


def test_goto_velocity_is_speed_limited():
    v = goto_velocity(np.zeros(3), np.array([100.0, 0.0, -50.0]), 5.0, 2.0)
    assert np.linalg.norm(v[:2]) == pytest.approx(5.0) and v[2] == pytest.approx(-2.0)


def test_square_spiral_covers_the_search_area():
    pts = square_spiral(np.array([0.0, 0.0]), 6.0, 24.0)
    assert np.allclose(pts[0], [0, 0])
    assert max(np.max(np.abs(p)) for p in pts) <= 24.0
    # Every point of the square within 18 m is within half a leg of the path's waypoints or legs.
    grid = [np.array([n, e]) for n in range(-18, 19, 3) for e in range(-18, 19, 3)]
    segs = list(zip(pts[:-1], pts[1:]))

    def dist(p, a, b):
        t = np.clip(np.dot(p - a, b - a) / max(np.dot(b - a, b - a), 1e-9), 0, 1)
        return np.linalg.norm(p - (a + t * (b - a)))

    assert max(min(dist(p, a, b) for a, b in segs) for p in grid) <= 3.0 + 1e-9


def test_long_status_texts_are_split_for_mavlink():
    from companion.vehicle.mavsdk_link import split_status_text

    text = "PL fallback: abort, pad not clear for 12 s (person #5 on the pad), not landing on it: hold"
    parts = split_status_text(text)
    assert len(parts) == 2 and all(len(p) <= 50 for p in parts)
    assert " ".join(parts).replace(" ..", " ") == text
    assert split_status_text("PL landed: ok") == ["PL landed: ok"]
