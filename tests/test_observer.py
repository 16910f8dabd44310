"""The ground observer node: its geometry and ranging on rendered frames, its tracks, its
ADSB_VEHICLE reports over real MAVLink, and the landing's traffic check."""

import math
import time

import cv2
import numpy as np
import pytest

from companion.camera import CameraModel
from companion.config import AirTrackingConfig, TrafficConfig, load_camera
from companion.errors import ConfigError
from companion.estimation.air_tracks import AirTracker
from companion.geometry import ned_to_geodetic, rot_ned_from_body, rot_ned_from_sky_camera
from companion.observer.measure import measure
from companion.safety.traffic import TrafficWatch
from companion.training.sky import MultirotorLook
from companion.vehicle.adsb import AdsbPublisher, TrafficListener
from companion.vehicle.mavlink2 import mavutil
from sitl.ground_node import SkyRenderer, free_udp_port

from .conftest import REPO

GROUND_CAMERA = REPO / "config" / "camera_ground.yaml"
REF = (47.397742, 8.545594, 488.3)


def test_a_camera_looking_straight_up_has_north_at_the_image_top_and_west_at_its_right():
    r = rot_ned_from_sky_camera(90.0, 180.0)
    np.testing.assert_allclose(r @ [0, 0, 1], [0, 0, -1], atol=1e-12)  # optical axis: up
    np.testing.assert_allclose(r @ [0, -1, 0], [1, 0, 0], atol=1e-12)  # image top: north
    np.testing.assert_allclose(r @ [1, 0, 0], [0, -1, 0], atol=1e-12)  # image right: west
    tilted = rot_ned_from_sky_camera(60.0, 90.0)
    axis = tilted @ [0, 0, 1]
    assert math.degrees(math.asin(-axis[2])) == pytest.approx(60.0)
    assert math.degrees(math.atan2(axis[1], axis[0])) == pytest.approx(90.0)


@pytest.mark.parametrize("height_m, tolerance", [(8.0, 0.03), (25.0, 0.04), (45.0, 0.05), (55.0, 0.05)])
def test_the_height_comes_from_the_silhouette_anywhere_in_a_tilted_distorted_view(height_m, tolerance):
    cam = CameraModel.from_config(load_camera(GROUND_CAMERA))
    rot = rot_ned_from_sky_camera(80.0, 200.0)  # leaning 10 degrees off vertical
    renderer = SkyRenderer(cam, rot, np.zeros(3), [MultirotorLook(), MultirotorLook(arms=6, width_m=0.9)], 3, 2.0)
    rng = np.random.default_rng(4)
    for look, width in ((0, 0.56), (1, 0.9)):
        errors = []
        for _ in range(5):
            pos = np.array([*rng.uniform(-0.3, 0.3, 2) * height_m, -height_m])
            img, boxes = renderer.render([(look, pos, rot_ned_from_body(0.0, 0.0, rng.uniform(0, 2 * math.pi)))])
            if not boxes:
                continue
            m = measure(cam, rot, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), boxes[0], 0.0, width)
            if m is None:
                continue
            assert m.from_silhouette
            errors.append(abs(m.height_m - height_m) / height_m)
            assert np.hypot(*(m.offset_ned[:2] - pos[:2])) < 0.02 * height_m
        assert len(errors) >= 3
        assert max(errors) < tolerance, errors


def test_the_enclosing_circle_is_exact_on_the_level_planes_small_coordinates():
    # A far drone's outline on the plane one metre above the camera: 0.01 across, 0.2 off axis.
    # OpenCV alone returned radii up to 3x too small there (the 207 % height in the observer table).
    from companion.observer.measure import enclosing_circle

    rng = np.random.default_rng(2)
    for centre, radius in [((0.12, -0.15), 0.005), ((-0.2, 0.03), 0.0021), ((3.0, 1.0), 0.8)]:
        a = rng.uniform(0, 2 * math.pi, 40)
        pts = np.column_stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)])
        (x, y), r = enclosing_circle(pts, 1108.5)
        assert r == pytest.approx(radius, rel=0.01) and math.hypot(x - centre[0], y - centre[1]) < 0.01 * radius


@pytest.mark.parametrize("part", ["quadrant", "left half", "centre third"])
def test_a_box_on_part_of_a_drone_still_ranges_the_whole_drone(part):
    # The detector sometimes boxes one rotor or the body alone; ranging that box would put the
    # drone two or three times too high.
    cam = CameraModel.from_config(load_camera(GROUND_CAMERA))
    rot = rot_ned_from_sky_camera(80.0, 200.0)
    renderer = SkyRenderer(cam, rot, np.zeros(3), [MultirotorLook()], 3, 2.0)
    img, boxes = renderer.render([(0, np.array([2.0, -1.0, -20.0]), rot_ned_from_body(0.0, 0.0, 0.7))])
    x1, y1, x2, y2 = boxes[0]
    w, h = x2 - x1, y2 - y1
    box = {"quadrant": (x1, y1, x1 + w / 2, y1 + h / 2), "left half": (x1, y1, x1 + w / 2, y2),
           "centre third": (x1 + w / 3, y1 + h / 3, x2 - w / 3, y2 - h / 3)}[part]
    m = measure(cam, rot, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), box, 0.0, 0.56)
    assert m is not None and m.from_silhouette
    assert m.height_m == pytest.approx(20.0, rel=0.03)


def test_a_drone_cut_by_the_frame_edge_is_not_ranged():
    cam = CameraModel.from_config(load_camera(GROUND_CAMERA))
    grey = np.full((cam.height, cam.width), 200, np.uint8)
    grey[100:140, 0:30] = 40
    assert measure(cam, np.eye(3), grey, (0.0, 100.0, 30.0, 140.0), 0.0, 0.56) is None


def test_a_track_follows_a_drone_that_climbs_and_a_second_drone_gets_its_own_track():
    from companion.estimation.air_tracks import AirMeasurement

    tracker = AirTracker(AirTrackingConfig())
    rng = np.random.default_rng(0)
    for k in range(60):
        t = 0.1 * k
        a = np.array([2.0, -1.0, -(15.0 + min(max(t - 2.0, 0.0), 2.0) ** 2)])  # accelerates up 4 m
        b = np.array([-6.0, 5.0, -30.0])
        ms = [AirMeasurement(t, p * (1 + rng.normal(0, 0.02)), (0, 0, 1, 1), 1108 * 0.56 / -p[2], True) for p in (a, b)]
        confirmed = tracker.step(t, ms)
    assert len(confirmed) == 2
    heights = sorted(-tr.position[2] for tr in confirmed)
    assert heights[0] == pytest.approx(19.0, abs=0.5) and heights[1] == pytest.approx(30.0, abs=1.0)
    for _ in range(25):  # both leave the view: their tracks age out
        t += 0.1
        confirmed = tracker.step(t, [])
    assert confirmed == []


def test_adsb_reports_reach_a_listener_over_mavlink_with_position_velocity_and_identity():
    port = free_udp_port()
    listener = TrafficListener(f"udpin:127.0.0.1:{port}").open()
    pub = AdsbPublisher([f"udpout:127.0.0.1:{port}"], 42, 156, 0xF10000, "OBS")
    try:
        lat, lon, alt = ned_to_geodetic([10.0, -4.0, -20.0], REF)
        deadline = time.monotonic() + 3.0
        while not listener.reports(time.monotonic(), 5.0) and time.monotonic() < deadline:
            pub.heartbeat(time.monotonic())
            pub.send(7, lat, lon, alt, (3.0, 4.0, -1.0), 0.0)
            time.sleep(0.05)
        (r,) = listener.reports(time.monotonic(), 5.0)
    finally:
        pub.close()
        listener.close()
    assert r.icao == 0xF10007 and r.callsign == "OBS0007" and r.source_system == 42
    assert r.latitude_deg == pytest.approx(lat, abs=1e-7) and r.longitude_deg == pytest.approx(lon, abs=1e-7)
    assert r.altitude_m == pytest.approx(alt, abs=0.001)
    assert r.velocity_ne == pytest.approx((3.0, 4.0), abs=0.02) and r.climb_m_s == pytest.approx(1.0)
    assert r.emitter_type == mavutil.mavlink.ADSB_EMITTER_TYPE_UAV


class FakeReports:
    def __init__(self):
        self.now = []

    def reports(self, now, max_age_s):
        return [r for r in self.now if now - r.measured_t <= max_age_s]


OWN = np.array([0.5, 0.0, -12.0])  # our position in the local frame; REF is our geodetic fix


def _report(icao, ned, t):
    """A report of an aircraft at local NED `ned`."""
    from companion.vehicle.adsb import TrafficReport

    lat, lon, alt = ned_to_geodetic(np.asarray(ned, float) - OWN, REF)
    return TrafficReport(icao, f"OBS{icao & 0xFFF:04d}", lat, lon, alt, (0.0, 0.0), 0.0, 14, t, 0.0, 42)


def test_the_traffic_watch_ignores_our_own_report_and_flags_another_aircraft_in_the_cylinder():
    own = OWN
    pad = np.array([0.0, 0.0, 0.0])
    feed = FakeReports()
    watch = TrafficWatch(TrafficConfig(enabled=True, radius_m=10.0, ceiling_m=40.0, max_age_s=3.0), feed,
                         lambda: (own, REF))
    feed.now = [_report(1, own + [1.0, -0.5, 1.5], 100.0)]  # the node's report of us: a little off
    assert watch.intruders(100.0, pad) == []
    feed.now.append(_report(2, [6.0, 5.0, -15.0], 100.0))  # 7.8 m from the pad, 15 m up: inside
    (i,) = watch.intruders(100.2, pad)
    assert i.name == "OBS0002" and i.distance_m == pytest.approx(7.81, abs=0.05) and i.height_m == pytest.approx(15.0, abs=0.05)
    feed.now = [_report(1, own, 101.0), _report(2, [20.0, 0.0, -15.0], 101.0)]  # it left the cylinder
    assert watch.intruders(101.0, pad) == []
    feed.now = [_report(1, own, 102.0), _report(3, [2.0, 0.0, -60.0], 102.0)]  # above the ceiling
    assert watch.intruders(102.0, pad) == []
    feed.now = [_report(1, own, 103.0), _report(4, [2.0, 0.0, -20.0], 99.0)]  # a stale report
    assert watch.intruders(103.0, pad) == []


def test_an_observer_file_with_a_bad_field_is_refused_by_name(tmp_path):
    from companion.config import load_observer

    text = (REPO / "config" / "observer_sim.yaml").read_text().replace("elevation_deg: 90.0", "elevation_deg: 5.0")
    p = tmp_path / "node.yaml"
    p.write_text(text.replace("camera: camera_ground.yaml", f"camera: {GROUND_CAMERA}"))
    with pytest.raises(ConfigError, match=r"pointing.elevation_deg.*5.0"):
        load_observer(p)


def test_a_users_own_yolo11_export_plugs_into_the_observer(tmp_path):
    """An ultralytics-layout model ([1, 4 + C, N]) with other classes beside the drone: only drones are
    tracked, and the node ranges the drone where the model put it."""
    from companion.config import load_observer
    from companion.observer.node import ObserverNode
    from companion.sensors.frames import Frame

    from .test_onnx_formats import constant_model

    out = np.zeros((1, 4 + 3, 6))
    out[0, :4, 2] = [32, 30, 2, 2]  # in the 64 px input: the frame's (640, 440), 40 px wide
    out[0, 4 + 1, 2] = 0.9  # class 1: drone
    out[0, :4, 4] = [10, 20, 2, 2]
    out[0, 4 + 2, 4] = 0.95  # class 2: a bird, not tracked
    model = constant_model(tmp_path / "yolo11.onnx", out)
    cfg = (REPO / "config" / "observer_sim.yaml").read_text().replace("camera: camera_ground.yaml", f"camera: {GROUND_CAMERA}")
    (tmp_path / "node.yaml").write_text(cfg)
    loaded = load_observer(tmp_path / "node.yaml", [f"detector.model={model}", "detector.format=yolo11", "detector.input_size=64",
                                                   "detector.labels=[person, drone, bird]", "detector.classes=[drone]"])
    node = ObserverNode(loaded, publisher=AdsbPublisher([], 42, 156, 0xF10000, "OBS"))
    img = np.full((960, 1280, 3), 210, np.uint8)
    cv2.circle(img, (640, 440), 20, (40, 40, 40), -1, cv2.LINE_AA)
    for k in range(4):
        tracks = node.process(Frame(img, 0.1 * k, k + 1, 0.1 * k))
    (tr,) = tracks
    assert -tr.position[2] == pytest.approx(1108.5 * 0.56 / 40.5, rel=0.05)
