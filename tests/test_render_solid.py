"""The simulator's solid world: obstacles standing on the ground in perspective, their shadows and
the vehicle's, the textured grounds and the clouds. Judged against pinhole geometry, not against
pictures."""

import math

import cv2
import numpy as np
import pytest

from companion.camera import CameraModel
from companion.pads import pad_geometry_of
from sitl.render import (
    DETAIL_HALF_SIZE_M,
    DETAIL_PX_PER_M,
    GROUND_HALF_SIZE_M,
    GROUND_PX_PER_M,
    MICRO_HALF_SIZE_M,
    MICRO_PX_PER_M,
    SceneRenderer,
    camera_pose,
    ground_layers,
    shadow_on_ground,
    sun_direction,
)
from sitl.safety_study import STUDY_GROUNDS, random_world
from sitl.scenario import Clouds, Ground, ObstacleWaypoint, Scenario, SimObstacle, Sun

FAR_PAD = (60.0, 60.0)  # the pad out of view where it would get in the way


@pytest.fixture(scope="module")
def camera(demo_mission):
    return CameraModel.from_config(demo_mission.camera)


@pytest.fixture(scope="module")
def pinhole(camera):
    """The demo camera without its lens distortion: rendered pixels are pinhole projections."""
    return CameraModel(matrix=camera.matrix.copy(), distortion=np.zeros(5), width=camera.width, height=camera.height)


@pytest.fixture(scope="module")
def pad(demo_mission):
    return pad_geometry_of(demo_mission.mission.pad)


def box(size=(0.8, 0.8), height=1.0, north=0.0, east=0.0):
    return SimObstacle(kind="box", size_m=size, height_m=height, path=(ObstacleWaypoint(north_m=north, east_m=east),))


def down_pose(north, east, height, yaw=0.0):
    """A camera looking straight down (its mount offset none: the pose is the camera's)."""
    return camera_pose(np.array([north, east, -height]), 0.0, 0.0, yaw, (0.0, 0.0, 0.0), 0.0)


def project(cam: CameraModel, pose, points_ned) -> np.ndarray:
    """NED points -> pinhole pixels."""
    c = (np.asarray(points_ned, float) - pose.position_ned) @ pose.rotation_cam_from_ned.T
    return c[:, :2] / c[:, 2:3] * np.diag(cam.matrix)[:2] + cam.matrix[:2, 2]


def to_ground(cam: CameraModel, pose, px) -> np.ndarray:
    """Ideal pixel -> (north, east) where its ray meets the ground."""
    ray = np.array([(px[0] - cam.matrix[0, 2]) / cam.matrix[0, 0], (px[1] - cam.matrix[1, 2]) / cam.matrix[1, 1], 1.0])
    d = pose.rotation_cam_from_ned.T @ ray
    c = pose.position_ned
    return c[:2] + d[:2] * (-c[2] / d[2])


def polygon_centroid(px) -> np.ndarray:
    m = cv2.moments(np.asarray(px, np.float32))
    return np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])


# ----------------------------------------------------------------------------- solid obstacles


def test_default_heights_and_the_scenario_sections():
    assert SimObstacle(kind="person", path=(ObstacleWaypoint(north_m=0, east_m=0),)).height == 1.75
    assert SimObstacle(kind="car", path=(ObstacleWaypoint(north_m=0, east_m=0),)).height == 1.5
    assert box(height=None).height == 0.4 and box(height=2.0).height == 2.0
    sc = Scenario.model_validate({"name": "x", "sun": {"azimuth_deg": 10, "azimuth_rate_deg_s": 2},
                                  "ground": {"texture": "gravel"}, "clouds": {"count": 2}})
    assert sc.sun.elevation_deg == 55 and sc.ground.texture == "gravel" and sc.clouds.count == 2
    assert Scenario(name="y").ground.texture == "procedural"  # the default: frames as they were
    with pytest.raises(ValueError):
        Scenario.model_validate({"name": "z", "ground": {"texture": "lava"}})


def top_face_centroid(img: np.ndarray) -> np.ndarray:
    """The cardboard top (lit from straight above) against the green ground and the darker sides."""
    b, g, r = cv2.split(img.astype(np.int16))
    mask = cv2.morphologyEx(((r > 150) & (b < 125)).astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    ys, xs = np.nonzero(mask)
    assert len(xs) > 100, "no top face in view"
    hull = cv2.convexHull(np.column_stack([xs, ys]).astype(np.float32))  # the tape across it left out of the mask
    return polygon_centroid(hull.reshape(-1, 2)) + 0.5  # pixel centres to their areas' middle


@pytest.mark.parametrize("north, east, height", [(0.0, 0.0, 5.0), (-0.6, 1.2, 5.0), (0.5, -1.0, 4.0), (1.2, 1.6, 6.0)])
def test_a_box_1m_tall_shows_the_parallax_of_its_height(pinhole, pad, north, east, height):
    """Its top is where a pinhole camera puts a face 1 m up, not where the ground under it is."""
    o = box()
    r = SceneRenderer(pinhole, pad, FAR_PAD, 0.0, seed=2, obstacles=(o,), sun=Sun(elevation_deg=90, shadows=False))
    heading = 0.3
    pose = down_pose(north, east, height)
    img = r.render(pose, None, np.array([[1.0, 0.0, 0.0, heading]]))
    measured = top_face_centroid(img)
    c, s = math.cos(heading), math.sin(heading)
    along, across = np.array([c, s]) * 0.4, np.array([-s, c]) * 0.4
    top = [[*(k1 * along + k2 * across), -1.0] for k1, k2 in ((1, -1), (1, 1), (-1, 1), (-1, -1))]
    quad = project(pinhole, pose, top)
    assert np.all((quad > 0) & (quad < [pinhole.width, pinhole.height]))  # all of it in view
    predicted = polygon_centroid(quad)
    under = project(pinhole, pose, [[0.0, 0.0, 0.0]])[0]  # the ground point under its centre
    # what pinhole geometry predicts: the top displaced from the ground point by its height
    predicted_parallax = predicted - under
    measured_parallax = measured - under
    assert np.linalg.norm(measured_parallax - predicted_parallax) < 1.5, (measured_parallax, predicted_parallax)
    offset = math.hypot(north, east)
    if offset > 1:  # seen from the side: the parallax is large, and away from the image centre
        expected = pinhole.fx * offset * (1 / (height - 1.0) - 1 / height)
        assert np.linalg.norm(predicted_parallax) == pytest.approx(expected, rel=0.02)
        assert np.linalg.norm(measured_parallax) > 50


def test_faces_near_or_behind_the_camera_are_skipped_not_a_crash(camera, pad):
    car = SimObstacle(kind="car", path=(ObstacleWaypoint(north_m=0, east_m=0),))
    r = SceneRenderer(camera, pad, FAR_PAD, 0.0, obstacles=(car, box(height=0.4, north=3.0)), sun=Sun(shadows=False))
    st = np.array([[1.0, 0.0, 0.0, 0.2], [1.0, 3.0, 0.0, 0.0]])
    poses = [
        down_pose(0.0, 0.0, 1.0),  # inside the car: its cabin's top above the camera
        down_pose(3.0, 0.6, 0.4),  # level with the box's top: that face in the camera's plane
        camera_pose(np.array([2.0, 0.0, -0.3]), 0.0, math.radians(80), 0.0, (0.0, 0.0, 0.0), 0.0),  # looking ahead
    ]
    for pose in poses:
        img = r.render(pose, None, st, t=1.0, vehicle=(pose.position_ned, 0.0))
        assert img.shape == (camera.height, camera.width, 3)
    # Inside the box every face of it is behind the camera or reaches behind it: none is drawn.
    inside = down_pose(3.0, 0.0, 0.2)
    assert np.array_equal(r.render(inside, None, st), r.render(inside, None, st * [0, 1, 1, 1]))


def test_the_person_drawn_is_the_body_not_the_footprint(pinhole, pad):
    person = SimObstacle(kind="person", path=(ObstacleWaypoint(north_m=0, east_m=0),))
    r = SceneRenderer(pinhole, pad, FAR_PAD, 0.0, obstacles=(person,), sun=Sun(shadows=False))
    pose = down_pose(0.0, 0.0, 6.0)
    changed = np.any(r.render(pose, None, np.array([[1.0, 0, 0, 0]])) != r.render(pose, None, np.array([[0.0, 0, 0, 0]])), axis=2)
    area_px = changed.sum()
    k = pinhole.fx
    top_px = 0.3 * 0.5 * (k / (6.0 - 1.75)) ** 2  # the head and shoulders from straight above
    footprint_px = 1.2 * 1.2 * (k / 6.0) ** 2
    assert top_px * 0.8 < area_px < 0.4 * footprint_px


def test_a_person_lying_down_and_a_flat_photograph(pinhole, pad):
    pose = down_pose(0.0, 0.0, 5.0)
    lying = SimObstacle(kind="person", posture="lying", path=(ObstacleWaypoint(north_m=0, east_m=0),))
    flat = SimObstacle(kind="person", posture="flat", path=(ObstacleWaypoint(north_m=0, east_m=0),))
    assert lying.size == (2.0, 0.9) and flat.size == (1.2, 1.2)
    for o, area_m2, top_m in ((lying, 1.75 * 0.5, 0.25), (flat, 1.2 * 1.2, 0.0)):
        r = SceneRenderer(pinhole, pad, FAR_PAD, 0.0, obstacles=(o,), sun=Sun(shadows=False))
        on = r.render(pose, None, np.array([[1.0, 0, 0, 0]]))
        changed = np.any(on != r.render(pose, None, np.array([[0.0, 0, 0, 0]])), axis=2).sum()
        assert changed == pytest.approx(area_m2 * (pinhole.fx / (5.0 - top_m)) ** 2, rel=0.1)
        shadowed = SceneRenderer(pinhole, pad, FAR_PAD, 0.0, obstacles=(o,), sun=Sun(elevation_deg=30))
        cast = np.any(shadowed.render(pose, None, np.array([[1.0, 0, 0, 0]])) != on, axis=2).sum()
        assert (cast > 0.3 * changed) if top_m > 0 else (cast == 0)  # a photograph casts no shadow


# ----------------------------------------------------------------------------- shadows


def shadow_centroid_ne(cam, r, pose, st_on, st_off, exclude_points, t=0.0, vehicle=None):
    """Where the darkening by an obstacle (or the vehicle) is, on the ground."""
    on = cv2.cvtColor(r.render(pose, None, st_on, t=t, vehicle=vehicle), cv2.COLOR_BGR2GRAY).astype(float)
    off = cv2.cvtColor(r.render(pose, None, st_off, t=t), cv2.COLOR_BGR2GRAY).astype(float)
    ratio = on / np.maximum(off, 1.0)
    keep = np.ones(on.shape, np.uint8)
    if exclude_points is not None:  # the obstacle itself
        hull = cv2.convexHull(project(cam, pose, exclude_points).astype(np.float32)).astype(np.int32)
        cv2.fillConvexPoly(keep, hull, 0)
        keep = cv2.erode(keep, np.ones((7, 7), np.uint8))
    weight = np.clip(1.0 - ratio, 0.0, 1.0) * keep * (ratio < 0.9)
    assert weight.sum() > 50, "no shadow in view"
    ys, xs = np.mgrid[0:on.shape[0], 0:on.shape[1]]
    px = np.array([(xs * weight).sum(), (ys * weight).sum()]) / weight.sum()
    return to_ground(cam, pose, px), ratio[weight > 0.2]


def box_corners(height=1.0, half=0.25):
    return [[n, e, z] for z in (0.0, -height) for n, e in ((half, -half), (half, half), (-half, half), (-half, -half))]


@pytest.mark.parametrize("azimuth, t, rate", [(0.0, 0.0, 0.0), (90.0, 0.0, 0.0), (225.0, 0.0, 0.0), (0.0, 45.0, 2.0)])
def test_the_shadow_falls_away_from_the_sun_and_moves_with_it(pinhole, pad, azimuth, t, rate):
    sun = Sun(azimuth_deg=azimuth, elevation_deg=45.0, azimuth_rate_deg_s=rate, shadow_darkness=0.55)
    r = SceneRenderer(pinhole, pad, FAR_PAD, 0.0, obstacles=(box(size=(0.5, 0.5)),), sun=sun)
    pose = down_pose(0.0, 0.0, 6.0)
    centre, ratios = shadow_centroid_ne(pinhole, r, pose, np.array([[1.0, 0, 0, 0]]), np.array([[0.0, 0, 0, 0]]),
                                        box_corners(), t=t)
    az = math.radians(azimuth + rate * t)
    away = -np.array([math.cos(az), math.sin(az)])
    # The visible shadow: the prism's hull along the sun, less the box's footprint.
    ground = shadow_on_ground(np.array(box_corners()), sun_direction(sun, t))
    hull = cv2.convexHull(ground.astype(np.float32)).reshape(-1, 2)
    expected_reach = float(np.max(hull @ away))  # 1 m tall at 45 deg: 1 m (plus the half-width)
    bearing = math.degrees(math.atan2(centre[1], centre[0]) - math.atan2(away[1], away[0]))
    assert abs((bearing + 180) % 360 - 180) < 8, (centre, away)
    assert 0.3 * expected_reach < float(centre @ away) < 0.8 * expected_reach
    assert np.median(ratios) == pytest.approx(0.55, abs=0.08)  # the light a shadow keeps


def test_the_vehicle_casts_its_own_shadow_where_the_sun_puts_it(pinhole, pad):
    sun = Sun(azimuth_deg=135.0, elevation_deg=70.0)
    r = SceneRenderer(pinhole, pad, FAR_PAD, 0.0, sun=sun)
    vehicle = np.array([1.0, -2.0, -3.0])
    pose = down_pose(*vehicle[:2], 3.0)
    centre, _ = shadow_centroid_ne(pinhole, r, pose, None, None, None, vehicle=(vehicle, 0.4))
    expected = shadow_on_ground(vehicle[None], sun_direction(sun, 0.0))[0]
    assert np.linalg.norm(expected - vehicle[:2]) == pytest.approx(3.0 / math.tan(math.radians(70)), rel=1e-6)
    assert np.linalg.norm(centre - expected) < 0.03, (centre, expected)
    no_shadows = SceneRenderer(pinhole, pad, FAR_PAD, 0.0, sun=Sun(shadows=False))
    assert np.array_equal(no_shadows.render(pose, vehicle=(vehicle, 0.4)), no_shadows.render(pose))


def test_the_camera_process_draws_the_vehicle_shadow_from_the_truth(demo_mission, pad):
    """sitl/camera.py hands the renderer the world's time and the vehicle's true position."""
    from sitl.camera import CameraSimulator
    from sitl.harness import TruthSample

    cam = CameraModel.from_config(demo_mission.camera)
    mount = demo_mission.vehicle.camera_mount
    truth = TruthSample(100.0, np.array([0.0, 0.0, -2.5]), np.zeros(3), 0.0, 0.0, 0.0, False, True,
                        np.zeros(3), np.zeros((8, 4)), np.zeros((4, 5)))
    frames = {}
    for shadows in (True, False):
        sc = Scenario.model_validate({"name": "shadow", "sun": {"azimuth_deg": 180, "elevation_deg": 75, "shadows": shadows},
                                      "camera": {"noise_sigma": 0}})
        sim = CameraSimulator(lambda: truth, np.zeros(3), 0.0, cam, mount, pad, sc.camera, 0, sc)
        frames[shadows] = sim._render_now()[0].astype(float)
    darker = frames[True] < 0.8 * frames[False]
    assert darker.any(axis=2).sum() > 500  # the quadcopter's silhouette, 0.55 m, seen from 2.5 m


# ----------------------------------------------------------------------------- grounds


@pytest.mark.parametrize("kind", ["grass", "gravel", "brick", "asphalt"])
def test_each_ground_texture_loads_and_its_layers_agree(kind):
    coarse, detail, micro = ground_layers(kind, 3)
    assert coarse.shape == (int(2 * GROUND_HALF_SIZE_M * GROUND_PX_PER_M),) * 2 + (3,)
    assert detail[0].shape[0] == int(2 * DETAIL_HALF_SIZE_M * DETAIL_PX_PER_M)
    assert micro[0].shape[0] == int(2 * MICRO_HALF_SIZE_M * MICRO_PX_PER_M)
    # Each coarser layer is the finer one averaged where they overlap.
    n = detail[0].shape[0] * int(GROUND_PX_PER_M) // int(DETAIL_PX_PER_M)
    a = (coarse.shape[0] - n) // 2
    small = cv2.resize(detail[0], (n, n), interpolation=cv2.INTER_AREA).astype(float)
    assert np.abs(small - coarse[a:a + n, a:a + n]).mean() < 4.0
    n = micro[0].shape[0] * int(DETAIL_PX_PER_M) // int(MICRO_PX_PER_M)
    a = (detail[0].shape[0] - n) // 2
    small = cv2.resize(micro[0], (n, n), interpolation=cv2.INTER_AREA).astype(float)
    assert np.abs(small - detail[0][a:a + n, a:a + n]).mean() < 4.0
    b, g, r = (float(v) for v in coarse.reshape(-1, 3).mean(axis=0))
    if kind == "grass":
        assert g > r > b
    elif kind == "brick":
        assert r > g + 20 and r > b + 20
    else:
        assert max(b, g, r) - min(b, g, r) < 25  # grey
    assert not coarse.flags.writeable  # shared between renderers


def sharpness(img: np.ndarray) -> float:
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return float(np.abs(cv2.Laplacian(gray, cv2.CV_32F)).mean())


def test_a_textured_ground_stays_sharp_in_the_last_metre(camera, pad):
    """12 px/m is a blur from 0.5 m; the finer layers are what the camera sees there."""
    pose = down_pose(3.0, 2.5, 0.5)  # beside the pad, 0.5 m up
    flat = SceneRenderer(camera, pad, (0.0, 0.0), 0.0)
    gravel = SceneRenderer(camera, pad, (0.0, 0.0), 0.0, ground=Ground(texture="gravel"))
    assert sharpness(gravel.render(pose)) > 5 * sharpness(flat.render(pose))
    # From 12 m the detail layer (8 m round the pad) fills part of the view; beyond it is the
    # coarse layer, as it is without the finer ones.
    high = down_pose(3.0, 2.5, 12.0)
    coarse_only = SceneRenderer(camera, pad, (0.0, 0.0), 0.0, ground=Ground(texture="gravel"))
    coarse_only.layers = []
    a, b = (cv2.GaussianBlur(x.render(high), (0, 0), 3).astype(float) for x in (gravel, coarse_only))
    x_edge = int(camera.matrix[0, 2] + camera.fx * (DETAIL_HALF_SIZE_M + 0.5 - 2.5) / 12.0)  # east of the layer
    assert np.abs(a[:, x_edge:] - b[:, x_edge:]).mean() < 1.0
    assert np.abs(a[:, :x_edge - 60] - b[:, :x_edge - 60]).mean() < 4.0  # the coarse layer is the finer averaged


def test_the_same_seed_renders_the_same_frame(camera, pad):
    scene = dict(obstacles=(box(), SimObstacle(kind="person", path=(ObstacleWaypoint(north_m=1, east_m=1),))),
                 sun=Sun(azimuth_rate_deg_s=1.5), ground=Ground(texture="grass", wind_sway_px=2.0),
                 clouds=Clouds(count=2, size_m=12))
    st = np.array([[1.0, 0.5, -0.5, 0.3], [1.0, 1.5, 1.0, 1.0]])
    pose = down_pose(0.2, 0.1, 1.5)
    a = SceneRenderer(camera, pad, (0.0, 0.0), 0.5, seed=7, **scene).render(pose, None, st, t=3.3, vehicle=(pose.position_ned, 0.2))
    b = SceneRenderer(camera, pad, (0.0, 0.0), 0.5, seed=7, **scene).render(pose, None, st, t=3.3, vehicle=(pose.position_ned, 0.2))
    c = SceneRenderer(camera, pad, (0.0, 0.0), 0.5, seed=8, **scene).render(pose, None, st, t=3.3, vehicle=(pose.position_ned, 0.2))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_the_grass_sways_in_the_wind(camera, pad):
    pose = down_pose(0.8, 0.8, 1.0)
    still = SceneRenderer(camera, pad, (0.0, 0.0), 0.0, ground=Ground(texture="grass"))
    windy = SceneRenderer(camera, pad, (0.0, 0.0), 0.0, ground=Ground(texture="grass", wind_sway_px=2.0))
    assert np.array_equal(still.render(pose, t=0.0), still.render(pose, t=1.0))
    a, b = windy.render(pose, t=0.0).astype(float), windy.render(pose, t=0.5).astype(float)
    assert np.abs(a - b).mean() > 2.0  # it moves
    assert abs(a.mean() - b.mean()) < 1.0  # and stays grass


# ----------------------------------------------------------------------------- clouds


def test_clouds_drift_over_and_darken_the_ground(camera, pad):
    clouds = Clouds(count=1, size_m=30.0, speed_m_s=10.0, direction_deg=90.0, darkness=0.6)
    r = SceneRenderer(camera, pad, (0.0, 0.0), 0.0, clouds=clouds, sun=Sun(shadows=False))
    clear = SceneRenderer(camera, pad, (0.0, 0.0), 0.0, sun=Sun(shadows=False))
    pose = down_pose(0.0, 0.0, 10.0)
    bright = clear.render(pose).mean()
    means = [r.render(pose, t=float(t)).mean() for t in np.arange(0.0, 19.0, 1.0)]  # the field wraps in 18 s
    assert min(means) < 0.7 * bright  # under the cloud (it covers the view)
    assert max(means) == pytest.approx(bright, abs=0.5)  # and out of it again


# ----------------------------------------------------------------------------- the study


def test_the_study_draws_a_world_for_each_run_the_same_for_the_same_seed():
    worlds = [random_world(i, 5) for i in range(12)]
    assert worlds == [random_world(i, 5) for i in range(12)]
    assert worlds != [random_world(i, 6) for i in range(12)]
    assert {w["ground"]["texture"] for w in worlds} <= set(STUDY_GROUNDS)
    for w in worlds:
        assert 30 <= w["sun"]["elevation_deg"] <= 70 and 0 <= w["sun"]["azimuth_rate_deg_s"] <= 2
        assert w.get("clouds", {"count": 0})["count"] in (0, 1, 2)
        Scenario.model_validate({"name": "w", **w})
