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


def run_bench(loaded: LoadedMission, frames: int = 40, repeats: int = 3, threads: int = 2) -> list[StageTiming]:
    from sitl.render import SceneRenderer, camera_pose  # rendered input only; the stages are the product's

    cam = CameraModel.from_config(loaded.camera)
    from .pads import ArucoPadGeometry

    pad = ArucoPadGeometry.from_config(loaded.mission.pad.aruco)
    heading = math.radians(loaded.mission.pad.heading_deg)
    renderer = SceneRenderer(cam, pad, (0.0, 0.0), heading)
    mount = loaded.vehicle.camera_mount
    r_bc = camera_rotation_in_body(mount.yaw_deg)
    rng = np.random.default_rng(0)
    views = []
    for h in np.geomspace(20.0, 1.0, frames):
        roll, pitch = rng.normal(0, 0.03, 2)
        pos = np.array([*rng.normal(0, 0.05 * h, 2), -h])
        img = renderer.render(camera_pose(pos, roll, pitch, 0.3, mount.offset_frd_m, mount.yaw_deg))
        views.append((np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8), Pose(0.0, pos, roll, pitch, 0.3)))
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

    stage("ArUco pad detection + PnP", lambda v: detector.detect(v[0], 0.0, gravity(v)), views)
    try:
        from .perception.onnx_models import DEFAULT_OBSTACLE_LABELS, DEFAULT_OBSTACLE_MODEL, OnnxDetector, load_labels

        obstacle = OnnxDetector(DEFAULT_OBSTACLE_MODEL, load_labels(DEFAULT_OBSTACLE_LABELS), threads=threads)
        stage(f"obstacle detector (NanoDet-m 416, {threads} threads)", lambda v: obstacle.detect(v[0]), views[: max(5, frames // 4)])
    except Exception as exc:  # the model is optional for the landing itself
        results.append(StageTiming(f"obstacle detector: unavailable ({exc})", math.nan, math.nan, math.nan, math.nan))
    observations = [(detector.detect(v[0], 0.0, gravity(v)), v[1]) for v in views]
    observations = [(o, p) for o, p in observations if o is not None]
    est = TargetEstimator()
    stage("target estimator (measurement + Kalman update)",
          lambda op: est.add(measurement_from_observation(op[0], op[1], mount)), observations)
    ctl = CenteringController(loaded.mission.descent, loaded.vehicle)
    stage("centering controller (PID + cone)", lambda k: ctl.horizontal(k * 0.02, np.array([0.1, -0.05]), 3.0),
          list(range(frames)))
    return results


def format_bench(results: list[StageTiming]) -> str:
    lines = [f"{'stage':<48} {'median ms':>10} {'p99 ms':>8} {'FPS':>8} {'CPU ms/frame':>13}", "-" * 91]
    for r in results:
        lines.append(f"{r.stage:<48} {r.median_ms:>10.2f} {r.p99_ms:>8.2f} {r.fps:>8.0f} {r.cpu_ms_per_frame:>13.2f}")
    landing = [r for r in results if not r.stage.startswith("obstacle") and math.isfinite(r.median_ms)]
    total = sum(r.median_ms for r in landing)
    lines.append("-" * 91)
    lines.append(f"{'landing pipeline without obstacle detection':<48} {total:>10.2f} {'':>8} {1000 / total:>8.0f}")
    return "\n".join(lines)


def bench_json(results: list[StageTiming]) -> str:
    return json.dumps([asdict(r) for r in results], indent=2)
