"""`companion bench`: what each stage of the pipeline costs per frame on this machine.

Frames are rendered by the simulator's camera from a descent (20 m to 1 m over the pad) so
that every stage sees realistic input. Each stage is timed separately: median and p99 wall
time, the frame rate it alone would allow, and CPU seconds per frame (the energy proxy).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from .camera import CameraModel
from .config import LoadedMission
from .control.centering import CenteringController
from .daemon import make_pad_detector
from .estimation.target import TargetEstimator, measurement_from_observation
from .estimation.vehicle_state import Pose
from .geometry import camera_rotation_in_body, rot_ned_from_body
from .perception.tiling import TiledDetector


@dataclass
class StageTiming:
    stage: str
    median_ms: float
    p99_ms: float
    fps: float
    cpu_ms_per_frame: float


def _time(fn, items, repeats: int) -> StageTiming:
    walls, cpus = [], []
    for _ in range(repeats):
        for item in items:
            w0, c0 = time.perf_counter(), time.process_time()
            fn(item)
            walls.append(time.perf_counter() - w0)
            cpus.append(time.process_time() - c0)
    med = float(np.median(walls))
    return StageTiming("", med * 1e3, float(np.percentile(walls, 99)) * 1e3, 1.0 / med if med > 0 else math.inf,
                       float(np.mean(cpus)) * 1e3)


def render_descent(loaded: LoadedMission, cam: CameraModel, pad, frames: int) -> list[tuple[np.ndarray, Pose]]:
    """The bench's input: views of a descent from 20 m to 1 m over the pad, rendered by the
    simulator's camera (only the input is the simulator's; the stages timed are the product's)."""
    from sitl.render import SceneRenderer, camera_pose

    heading = math.radians(loaded.mission.pad.heading_deg)
    renderer = SceneRenderer(cam, pad, (0.0, 0.0), heading)
    mount = loaded.vehicle.camera_mount
    rng = np.random.default_rng(0)
    views = []
    for h in np.geomspace(20.0, 1.0, frames):
        roll, pitch = rng.normal(0, 0.03, 2)
        pos = np.array([*rng.normal(0, 0.05 * h, 2), -h])
        img = renderer.render(camera_pose(pos, roll, pitch, 0.3, mount.offset_frd_m, mount.yaw_deg))
        views.append((np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8), Pose(0.0, pos, roll, pitch, 0.3)))
    return views


def run_bench(loaded: LoadedMission, frames: int = 40, repeats: int = 3, threads: int = 2) -> list[StageTiming]:
    cam = CameraModel.from_config(loaded.camera)
    from .pads import pad_geometry_of

    pad = pad_geometry_of(loaded.mission.pad)
    mount = loaded.vehicle.camera_mount
    r_bc = camera_rotation_in_body(mount.yaw_deg)
    views = render_descent(loaded, cam, pad, frames)
    detector = make_pad_detector(loaded)
    results = []

    def stage(name, fn, items):
        t = _time(fn, items, repeats)
        t.stage = name
        results.append(t)

    import cv2

    encoded = [cv2.imencode(".jpg", v[0], [cv2.IMWRITE_JPEG_QUALITY, 90])[1] for v in views]
    stage("decode (JPEG, as from a camera)", lambda b: cv2.imdecode(b, cv2.IMREAD_COLOR), encoded)
    stage("undistort (precomputed maps)", lambda v: cam.undistort_image(v[0]), views)

    def gravity(v):
        p = v[1]
        return (rot_ned_from_body(p.roll, p.pitch, p.yaw) @ r_bc).T @ np.array([0.0, 0.0, 1.0])

    if loaded.mission.pad.type == "pattern":
        # The budget is per 640x480 frame through the network's tracking input (416 px).
        small = [cv2.resize(v[0], (640, 480), interpolation=cv2.INTER_AREA) for v in views]
        stage(f"pattern detector network (640x480, {detector.track.input_size} px input, {threads} thr)",
              detector.track.detect, small)
        stage(f"pattern detector network (searching, {detector.search.input_size} px input)",
              detector.search.detect, [v[0] for v in views[: max(5, frames // 4)]])
        stage("pattern pad: window + network + positioning + PnP", lambda v: detector.detect(v[0], 0.0, gravity(v)), views)
    else:
        stage("ArUco pad detection + PnP", lambda v: detector.detect(v[0], 0.0, gravity(v)), views)
    try:
        obstacle = _obstacle_detector(loaded, threads)
        stage(f"obstacle detector ({obstacle.input_size} px input, {threads} thr)", lambda v: obstacle.detect(v[0]),
              views[: max(5, frames // 4)])
        # The tiled path's cost is shown whether or not the mission turns it on: it decides the rate.
        tiles_cfg = loaded.mission.safety.obstacles.tiles
        tiled = obstacle if isinstance(obstacle, TiledDetector) else TiledDetector(obstacle, tiles_cfg.overlap_px,
                                                                                   tiles_cfg.whole_frame)
        h, w = views[0][0].shape[:2]
        stage(f"obstacle detector, {len(tiled.tiles(w, h))} tiles of {tiled.input_size} px"
              f"{' + whole' if tiled.whole_frame else ''}", lambda v: tiled.detect(v[0]), views[: max(3, frames // 8)])
        results.extend(_safety_stages(loaded, obstacle, max(8, frames // 2), repeats))
    except Exception as exc:  # the model is optional for the landing itself
        results.append(StageTiming(f"obstacle detector: unavailable ({exc})", math.nan, math.nan, math.nan, math.nan))
    results.append(_zone_stage(loaded, cam, pad, repeats))
    observations = [(detector.detect(v[0], 0.0, gravity(v)), v[1]) for v in views]
    observations = [(o, p) for o, p in observations if o is not None]
    est = TargetEstimator()
    stage("target estimator (measurement + Kalman update)",
          lambda op: est.add(measurement_from_observation(op[0], op[1], mount)), observations)
    ctl = CenteringController(loaded.mission.descent, loaded.vehicle)
    stage("centering controller (PID + gust observer)",
          lambda k: ctl.command(k * 0.02, np.array([0.1, -0.05]), 3.0, np.zeros(2), np.array([0.05, 0.02])), list(range(frames)))
    return results


# The safety budget is stated for a 640x480 frame: a 70 degree lens at that size.
SAFETY_FRAME = (640, 480)
SAFETY_HFOV_DEG = 70.0


def _obstacle_detector(loaded: LoadedMission, threads: int):
    from .daemon import make_obstacle_detector

    cfg = loaded.mission.safety.obstacles
    mission = loaded.mission.model_copy(update={"safety": loaded.mission.safety.model_copy(update={
        "enabled": True, "obstacles": cfg.model_copy(update={"source": "model", "threads": threads})})})
    return make_obstacle_detector(loaded.model_copy(update={"mission": mission}))


def render_safety_views(loaded: LoadedMission, cam: CameraModel, pad, frames: int) -> list[tuple[np.ndarray, Pose]]:
    """The safety stages' input: views from 8 m to 2 m of a person walking past the pad and a box
    on it, rendered by the simulator's camera."""
    from sitl.render import SceneRenderer, camera_pose
    from sitl.scenario import ObstacleWaypoint, SimObstacle

    mount = loaded.vehicle.camera_mount
    people = (SimObstacle(kind="person", path=(ObstacleWaypoint(north_m=1.5, east_m=1.0),)),
              SimObstacle(kind="box", path=(ObstacleWaypoint(north_m=0.1, east_m=-0.2),)))
    renderer = SceneRenderer(cam, pad, (0.0, 0.0), 0.0, seed=5, obstacles=people)
    rng = np.random.default_rng(1)
    views = []
    for k, height in enumerate(np.linspace(8.0, 2.0, frames)):
        pos = np.array([*rng.normal(0, 0.1, 2), -height])
        state = np.array([[1.0, 1.5 - 0.05 * k, 1.0, 0.0], [1.0, 0.1, -0.2, 0.0]])
        img = renderer.render(camera_pose(pos, 0.02, -0.02, 0.0, mount.offset_frd_m, mount.yaw_deg), None, state)
        views.append((np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8), Pose(k / 15, pos, 0.02, -0.02, 0.0)))
    return views


def _safety_stages(loaded: LoadedMission, obstacle, frames: int, repeats: int) -> list[StageTiming]:
    """Obstacle detection and every safety check, per 640x480 frame, on rendered descents with
    a person walking past the pad and a box on it."""
    from .config import CameraConfig, SafetyConfig
    from .estimation.ground import GroundProjector
    from .estimation.obstacle_tracks import GroundFootprint
    from .pads import ArucoPadGeometry
    from .perception.aruco_pad import ArucoPadDetector
    from .safety.monitor import PadLook, PadSafetyMonitor
    from .safety.occlusion import PadSurfaceCheck
    from .safety.overlap import footprint_on_ground

    w, h = SAFETY_FRAME
    f = w / 2 / math.tan(math.radians(SAFETY_HFOV_DEG / 2))
    cam = CameraModel.from_config(CameraConfig(image_size=(w, h), camera_matrix=((f, 0, w / 2), (0, f, h / 2), (0, 0, 1))))
    pad = ArucoPadGeometry.from_config(loaded.mission.pad.aruco)
    mount = loaded.vehicle.camera_mount
    views = render_safety_views(loaded, cam, pad, frames)
    pad_detector = ArucoPadDetector(pad, cam)
    surface = PadSurfaceCheck(pad, cam)
    projector = GroundProjector(cam, mount)
    monitor = PadSafetyMonitor(SafetyConfig(), pad.size_m, lambda: (np.zeros(2), 0.0), True)
    observations = [pad_detector.detect(v[0], 0.0) for v in views]

    def safety_only(i, dets=None):
        img, pose = views[i]
        obs = observations[i]
        rep = surface.check(img, obs) if obs is not None else None
        monitor.add_look(PadLook(pose.t, obs is not None, float(img[::16, ::16].mean()), rep))
        fps = [GroundFootprint(footprint_on_ground(d.box, lambda px: projector.to_ground(px, pose, 0.0)), d.label, d.score)
               for d in (dets or [])]
        view = projector.view_on_ground(pose, 0.0)
        monitor.add_detections(pose.t, fps, None if view is None else (lambda ne: True))
        return monitor.assess(pose.t, -pose.position_ned[2])

    detections = [obstacle.detect(v[0]) for v in views]
    idx = list(range(len(views)))
    out = []
    for name, fn in ((f"obstacle detector, {w}x{h} frame", lambda i: obstacle.detect(views[i][0])),
                     ("safety checks (ground, tracks, surface, verdict)", lambda i: safety_only(i, detections[i])),
                     (f"obstacle detection + safety checks, {w}x{h}", lambda i: safety_only(i, obstacle.detect(views[i][0])))):
        t = _time(fn, idx, repeats)
        t.stage = name
        out.append(t)
    return out


def render_zone_views(loaded: LoadedMission, cam: CameraModel, pad, seconds: float = 8.0, rate_hz: float = 10.0):
    """The landing-zone check's input: a sequence at its rate, flying in over the pad at 10 m and
    descending, with a person walking in and a box beside the pad (solid, with their heights)."""
    from sitl.render import SceneRenderer, camera_pose
    from sitl.scenario import ObstacleWaypoint, SimObstacle

    mount = loaded.vehicle.camera_mount
    things = (SimObstacle(kind="person", path=(ObstacleWaypoint(north_m=0.3, east_m=3.5),)),
              SimObstacle(kind="box", path=(ObstacleWaypoint(north_m=-1.4, east_m=0.5),)))
    renderer = SceneRenderer(cam, pad, (0.0, 0.0), math.radians(loaded.mission.pad.heading_deg), seed=3, obstacles=things)
    rng = np.random.default_rng(2)
    views = []
    for k in range(int(seconds * rate_hz)):
        t = k / rate_hz
        f = min(t / 2.0, 1.0)
        pos = np.array([-2.0 * (1 - f), 1.5 * (1 - f), -(10.0 - max(0.0, t - 2.0) * 1.2)])
        roll, pitch = 0.02 * math.sin(1.3 * t), 0.02 * math.sin(0.9 * t + 1)
        state = np.array([[1.0, 0.3, 3.5 - 1.2 * t, 0.0], [1.0, -1.4, 0.5, 0.0]])
        img = renderer.render(camera_pose(pos, roll, pitch, 0.0, mount.offset_frd_m, mount.yaw_deg), None, state)
        views.append((np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8), Pose(t, pos, roll, pitch, 0.0)))
    return views


def _zone_stage(loaded: LoadedMission, cam: CameraModel, pad, repeats: int) -> StageTiming:
    """The class-agnostic landing-zone check, per frame it judges (two frame pairs tracked), on a
    rendered approach and descent."""
    from .safety.landing_zone import LandingZoneCheck, zone_polygon

    cfg = loaded.mission.safety
    views = render_zone_views(loaded, cam, pad, rate_hz=cfg.zone.rate_hz)
    zone = zone_polygon(np.zeros(2), math.radians(loaded.mission.pad.heading_deg), pad.size_m, cfg.margin_m + cfg.zone.watch_m)
    checks = []

    def look(i):
        if i == 0:
            checks.append(LandingZoneCheck(cam, loaded.vehicle.camera_mount, cfg.zone))
        img, pose = views[i]
        checks[-1].look(img, pose.t, pose, 0.0, zone)

    t = _time(look, list(range(len(views))), repeats)
    t.stage = f"safety: landing-zone check ({cfg.zone.working_width_px} px, {cfg.zone.max_features} corners)"
    return t


def format_bench(results: list[StageTiming]) -> str:
    lines = [f"{'stage':<50} {'median ms':>10} {'p99 ms':>8} {'FPS':>8} {'CPU ms/frame':>13}", "-" * 93]
    for r in results:
        lines.append(f"{r.stage:<50} {r.median_ms:>10.2f} {r.p99_ms:>8.2f} {r.fps:>8.0f} {r.cpu_ms_per_frame:>13.2f}")
    # The per-frame chain: the network-only rows are parts of the pattern pad's row, and the
    # whole-frame search runs only until the pad is found.
    landing = [r for r in results if not r.stage.startswith(("obstacle", "safety", "pattern detector network"))
               and math.isfinite(r.median_ms)]
    total = sum(r.median_ms for r in landing)
    lines.append("-" * 93)
    lines.append(f"{'landing pipeline without obstacle detection':<50} {total:>10.2f} {'':>8} {1000 / total:>8.0f}")
    return "\n".join(lines)


def bench_json(results: list[StageTiming]) -> str:
    return json.dumps([asdict(r) for r in results], indent=2)
