"""The class-agnostic landing-zone check on rendered frames: solid things found by their parallax
and motion against the ground, flat things (textured ground, the printed pad, cloud shadows, the
vehicle's own shadow, a moving sun) never. Frames from the simulator's renderer, the poses the
companion would have (with the estimator's error); the check is the product's."""

import math

import numpy as np
import pytest

from companion.camera import CameraModel
from companion.config import SafetyConfig, load_mission
from companion.estimation.obstacle_tracks import GroundFootprint
from companion.estimation.vehicle_state import Pose
from companion.pads import pad_geometry_of
from companion.safety.landing_zone import LandingZoneCheck, zone_polygon
from companion.safety.monitor import PadSafetyMonitor
from sitl.render import SceneRenderer, camera_pose
from sitl.scenario import Clouds, Ground, ObstacleWaypoint, SimObstacle, Sun

from .conftest import DEMO_MISSION

RATE_HZ = 10.0


def fly_past(obstacles=(), states=lambda t, h: None, path=None, seconds=12.0, ground="procedural", seed=1,
             pose_error=True, lowest_m=1.5, ground_down_m=0.0, ring_m=None):
    """Looks of the check over a flight: path(t) -> (north, east, height) of the vehicle (default: in
    over the pad at 10 m, then down at 0.9 m/s); returns [(t, height, look)]."""
    loaded = load_mission(DEMO_MISSION)
    cam = CameraModel.from_config(loaded.camera)
    mount = loaded.vehicle.camera_mount
    pad = pad_geometry_of(loaded.mission.pad)
    heading = math.radians(loaded.mission.pad.heading_deg)
    renderer = SceneRenderer(cam, pad, (0.0, 0.0), heading, seed=seed, obstacles=obstacles, ground=Ground(texture=ground),
                             sun=Sun(azimuth_rate_deg_s=1.0), clouds=Clouds(count=2, size_m=12.0, speed_m_s=3.0))
    safety = loaded.mission.safety
    check = LandingZoneCheck(cam, mount, safety.zone.model_copy(update={"enabled": True}))
    zone = zone_polygon(np.zeros(2), heading, pad.size_m, safety.margin_m + safety.zone.watch_m if ring_m is None else ring_m)
    rng = np.random.default_rng(seed)
    path = path or (lambda t: (*(np.array([-3.0, 2.0]) * max(0.0, 1 - t / 3)), 10.0 - 0.9 * max(0.0, t - 3.5)))
    err, att = np.zeros(3), np.zeros(3)
    out = []
    for t in np.arange(0.0, seconds, 1 / RATE_HZ):
        n, e, h = path(t)
        if h < lowest_m:
            break
        pos = np.array([n, e, -h])
        roll, pitch = 0.02 * math.sin(1.3 * t), 0.03 * math.sin(0.9 * t + 1)
        img = renderer.render(camera_pose(pos, roll, pitch, 0.0, mount.offset_frd_m, mount.yaw_deg), None, states(t, h),
                              t=t, vehicle=(pos, 0.0))
        img = np.clip(img.astype(np.int16) + rng.normal(0, 2, img.shape).astype(np.int16), 0, 255).astype(np.uint8)
        if pose_error:  # the estimator's wander: a centimetre per look, a tenth of a degree
            err += rng.normal(0, 0.01, 3)
            att = 0.9 * att + rng.normal(0, 0.001, 3)
        out.append((t, h, check.look(img, t, Pose(t, pos + err, roll + att[0], pitch + att[1], att[2]), ground_down_m, zone)))
    return out


@pytest.mark.sim
@pytest.mark.parametrize("ground", ["grass", "gravel", "brick", "asphalt"])
def test_flat_textured_ground_with_moving_shadows_gives_no_finding(ground):
    looks = fly_past(ground=ground)
    found = [(round(t, 1), [f.kind for f in look.findings]) for t, _h, look in looks if look.findings]
    judged = sum(look.heights_judged for _t, _h, look in looks)
    assert judged >= 0.7 * len(looks), f"only {judged} of {len(looks)} looks could judge heights"
    assert not found, found


@pytest.mark.sim
def test_a_box_beside_the_pad_is_found_standing_with_its_height():
    box = SimObstacle(kind="box", size_m=(0.6, 0.6), height_m=1.0, path=(ObstacleWaypoint(north_m=-1.2, east_m=1.0),))
    looks = fly_past((box,), lambda t, h: np.array([[1.0, -1.2, 1.0, 0.0]]), seconds=8.0)
    standing = [f for _t, _h, look in looks for f in look.findings if f.kind == "standing"]
    assert len(standing) >= 10, f"{len(standing)} findings"
    heights = [f.height_m for f in standing]
    assert 0.7 <= float(np.median(heights)) <= 1.3, heights
    centres = np.array([f.footprint.centre_ne for f in standing])
    assert np.linalg.norm(np.median(centres, axis=0) - [-1.2, 1.0]) < 0.4, np.median(centres, axis=0)
    assert not [f for _t, _h, look in looks for f in look.findings if np.linalg.norm(f.footprint.centre_ne - [-1.2, 1.0]) > 1.0]


@pytest.mark.sim
def test_a_person_walking_in_is_found_moving_with_its_velocity():
    person = SimObstacle(kind="person", path=(ObstacleWaypoint(north_m=0.3, east_m=4.0),))
    looks = fly_past((person,), lambda t, h: np.array([[1.0, 0.3, 4.0 - 1.2 * max(0.0, t - 4.0), 0.0]]), seconds=6.5)
    moving = [f for t, _h, look in looks if t > 4.3 for f in look.findings if f.kind == "moving"]
    assert len(moving) >= 8, len(moving)
    v = np.median([f.footprint.velocity_ne for f in moving if f.footprint.velocity_ne is not None], axis=0)
    assert v[1] < -0.6 and abs(v[0]) < 0.4, v  # walking west at 1.2 m/s


@pytest.mark.sim
def test_hovering_judges_motion_but_no_heights():
    looks = fly_past(path=lambda t: (0.0, 0.0, 8.0), seconds=2.0, pose_error=False)
    assert all(look.judged and not look.heights_judged for _t, _h, look in looks[1:])


@pytest.mark.sim
@pytest.mark.parametrize("ground_high_m", [0.8, 0.85])
def test_a_camera_that_its_estimate_puts_decimetres_over_the_ground_is_no_failure(ground_high_m):
    # PX4's height estimate is 0.3-0.6 m off. Descending from 1.2 to 0.9 m with the ground estimated
    # this much too high, the camera is 0.4 m, then 0.1 m (by the estimate) over it: no height left
    # to search, and the check searched an empty grid and failed the landing (CI, test_px4_like).
    looks = fly_past(path=lambda t: (0.0, 0.0, 1.2 - 0.2 * t), seconds=1.5, pose_error=False, lowest_m=0.05,
                     ground_down_m=-ground_high_m, ring_m=0.0)
    judged = [look for _t, _h, look in looks if look.judged]
    assert len(judged) >= 0.8 * len(looks), [look.why for _t, _h, look in looks]
    assert not [f for look in judged for f in look.findings if f.kind == "standing"]


def test_a_zone_track_holds_names_its_height_and_survives_looks_that_cannot_judge_heights():
    cfg = SafetyConfig(zone={"enabled": True})
    monitor = PadSafetyMonitor(cfg, 1.2, lambda: (np.zeros(2), 0.0), False)
    square = np.array([[0.7, 0.0], [0.7, 0.3], [1.0, 0.3], [1.0, 0.0]])  # 0.1 m beyond the pad's edge
    for k in range(6):
        monitor.add_zone(k * 0.1, [GroundFootprint(square, "object", 0.9, height_m=1.2)], True)
    verdict = monitor.assess(0.6, 6.0)
    assert verdict.blocked and verdict.reason == f"object 1.2 m tall #{monitor.zone_tracker.tracks[0].id} 0.4 m inside the margin"
    # Hovering, the check sees no parallax: its silence is not the object's absence...
    for k in range(30):
        monitor.add_zone(0.6 + k * 0.1, [], False)
    assert monitor.assess(3.6, 6.0).blocked
    # ...but looks that can judge heights and find nothing there do clear it.
    for k in range(15):
        monitor.add_zone(3.6 + k * 0.1, [], True)
    assert not monitor.assess(5.1, 6.0).blocked
