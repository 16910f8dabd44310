"""The simulated ground observer node: an upward camera rendered from the truth, and the
product's observer code (companion.observer) running on its frames in a process of its own, as
on the node's own computer. It sees the vehicle and the scenario's intruders, and sends its
ADSB_VEHICLE reports to the URLs it is given; its record pairs each report with the truth.
"""

from __future__ import annotations

import asyncio
import math
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np

from companion.camera import CameraModel
from companion.config import load_observer
from companion.geometry import ned_to_geodetic, rot_ned_from_body, rot_ned_from_sky_camera
from companion.observer.node import ObserverNode
from companion.sensors.frames import FrameSource
from companion.training.sky import TRAIN, MultirotorLook, draw_parts, multirotor_parts, sky_background

from .harness import TruthSample, read_truth
from .scenario import GroundNode, Scenario

START_TIMEOUT_S = 30.0
NOISE_BANK_SIZE = 6
MIN_DEPTH_M = 0.3


class SkyRenderer:
    """The node camera's view: one sky (clouds fixed over a landing's minute) and the drones."""

    def __init__(self, camera: CameraModel, rot_ned_from_cam: np.ndarray, camera_ned: np.ndarray,
                 looks: list[MultirotorLook], seed: int, noise_sigma: float):
        self.camera = camera
        self.rot_cam_from_ned = rot_ned_from_cam.T
        self.camera_ned = np.asarray(camera_ned, float)
        self.parts = [multirotor_parts(look) for look in looks]
        rng = np.random.default_rng(seed)
        self.background = sky_background(rng, camera.height, camera.width, TRAIN)
        shape = (camera.height, camera.width, 3)
        self._noise = [rng.normal(0.0, noise_sigma, shape).astype(np.int16) for _ in range(NOISE_BANK_SIZE)] \
            if noise_sigma > 0 else []
        self._k = 0

    def render(self, drones: list[tuple[int, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, list]:
        """drones: (look index, position NED, rotation NED-from-body); far ones drawn first.
        Returns the image and the true silhouette boxes of the drones in it."""
        img = self.background.copy()
        boxes = []
        order = sorted(drones, key=lambda d: -float(np.linalg.norm(d[1] - self.camera_ned)))
        for look, pos, rot in order:
            r = self.rot_cam_from_ned @ rot
            t = self.rot_cam_from_ned @ (pos - self.camera_ned)
            parts_px = []
            for poly, bgr, alpha in self.parts[look]:
                p_cam = poly @ r.T + t
                if np.any(p_cam[:, 2] < MIN_DEPTH_M):
                    parts_px = None
                    break
                parts_px.append((self.camera.project(p_cam, np.zeros(3), np.zeros(3)), bgr, alpha))
            if parts_px:
                draw_parts(img, parts_px)
                pts = np.concatenate([q for q, _, _ in parts_px])
                x0, y0 = np.maximum(pts.min(0), 0)
                x1, y1 = np.minimum(pts.max(0), [self.camera.width, self.camera.height])
                if x1 > x0 + 1 and y1 > y0 + 1:
                    boxes.append((float(x0), float(y0), float(x1), float(y1)))
        if self._noise:
            self._k = (self._k + 1) % len(self._noise)
            img = np.clip(img.astype(np.int16) + self._noise[self._k], 0, 255).astype(np.uint8)
        return img, boxes


def drones_in(truth: TruthSample) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """(look index, position, attitude) of the vehicle (look 0) and each active intruder (1 + i)."""
    out = [(0, truth.pos, rot_ned_from_body(truth.roll, truth.pitch, truth.yaw))]
    for i, row in enumerate(truth.intruders):
        if row[0] > 0.5:
            out.append((1 + i, row[1:4].copy(), rot_ned_from_body(0.0, 0.0, row[4])))
    return out


class RenderedFrames(FrameSource):
    name = "node-camera"

    def __init__(self, renderer: SkyRenderer, truth, fps: float):
        super().__init__()
        self.renderer = renderer
        self.truth = truth
        self.period = 1.0 / fps
        self._next = time.monotonic()
        self.shown: list[tuple[float, list]] = []  # (capture time, [(look, north, east, down)])
        self.boxes: dict[float, list] = {}  # capture time -> true boxes (the ground-truth detector's)

    def _capture(self):
        time.sleep(max(0.0, self._next - time.monotonic()))
        self._next = max(self._next + self.period, time.monotonic())
        truth = self.truth()
        stamp = time.monotonic()
        drones = drones_in(truth)
        self.shown.append((stamp, [(k, *map(float, p)) for k, p, _ in drones]))
        img, boxes = self.renderer.render(drones)
        self.boxes[stamp] = boxes
        if len(self.boxes) > 64:
            self.boxes.pop(next(iter(self.boxes)))
        return img, stamp


class TruthDroneDetector:
    """The true silhouette boxes of each frame (scenario ground_node.detector: ground_truth)."""

    def __init__(self, frames: RenderedFrames):
        self.frames = frames

    def detect(self, image: np.ndarray, timestamp: float | None = None):
        from companion.perception.onnx_models import Detection

        return [Detection(b, 0.99, 0, "drone") for b in self.frames.boxes.get(timestamp, [])]


def node_camera_ned(node: GroundNode, pad_ned) -> np.ndarray:
    return np.array([pad_ned[0] + node.north_m, pad_ned[1] + node.east_m, -node.height_m])


def _node_main(truth_array, scenario_json: str, config_path: str, camera_ned, home_ref, outputs, overrides, pipe, stop,
               ready) -> None:
    scenario = Scenario.model_validate_json(scenario_json)
    node_cfg = scenario.ground_node
    lat, lon, alt = ned_to_geodetic(camera_ned, home_ref)
    overrides = [*overrides, f"position.latitude_deg={lat!r}", f"position.longitude_deg={lon!r}", f"position.altitude_amsl_m={alt!r}",
                 f"output.urls={list(outputs)!r}"]
    loaded = load_observer(config_path, overrides, need_model=node_cfg.detector == "model")
    p = loaded.observer.pointing
    true_rot = rot_ned_from_sky_camera(p.elevation_deg - node_cfg.pointing_error_deg, p.azimuth_deg, p.roll_deg)
    looks = [MultirotorLook(width_m=node_cfg.vehicle_width_m)] + \
            [MultirotorLook(arms=o.arms, width_m=o.width_m) for o in scenario.intruders]
    renderer = SkyRenderer(CameraModel.from_config(loaded.camera), true_rot, camera_ned, looks, scenario.seed,
                           node_cfg.noise_sigma)
    frames = RenderedFrames(renderer, lambda: read_truth(truth_array), node_cfg.fps)
    node = ObserverNode(loaded, TruthDroneDetector(frames) if node_cfg.detector == "ground_truth" else None)
    ready.set()

    async def main():
        halt = asyncio.Event()

        async def watch_stop():
            while not stop.is_set():
                await asyncio.sleep(0.05)
            halt.set()

        watcher = asyncio.create_task(watch_stop())
        frames.start()
        try:
            await node.run(frames, halt)
        finally:
            frames.stop()
            watcher.cancel()

    try:
        asyncio.run(main())
    finally:
        node.close()
        pipe.send({"reports": [(r.t, r.track_id, r.icao, *map(float, r.offset_ned), r.latitude_deg, r.longitude_deg,
                                r.altitude_amsl_m) for r in node.reports],
                   "shown": frames.shown, "camera_ned": list(map(float, camera_ned)),
                   "frames": node.frames_processed})


class SimulatedGroundNode:
    """The node's process; its record once stopped."""

    def __init__(self, truth_array, scenario: Scenario, scenario_path: Path, pad_ned, home_ref, outputs: list[str],
                 overrides: tuple[str, ...] = ()):
        cfg = scenario.ground_node
        if cfg is None:
            raise ValueError("the scenario has no ground_node")
        ctx = mp.get_context("spawn")
        self.camera_ned = node_camera_ned(cfg, pad_ned)
        self._pipe, child = ctx.Pipe()
        self._stop = ctx.Event()
        self._ready = ctx.Event()
        config_path = str((scenario_path.parent / cfg.config).resolve())
        self._proc = ctx.Process(target=_node_main, name="ground-node", daemon=True,
                                 args=(truth_array, scenario.model_dump_json(), config_path, self.camera_ned.tolist(),
                                       tuple(home_ref), [*outputs, *cfg.extra_outputs], list(overrides), child, self._stop,
                                       self._ready))
        self.record: dict | None = None

    def start(self) -> SimulatedGroundNode:
        self._proc.start()
        if not self._ready.wait(START_TIMEOUT_S):
            self._proc.kill()
            raise RuntimeError("simulated ground node did not start (its traceback is above)")
        return self

    @property
    def pid(self) -> int:
        return self._proc.pid

    def stop(self) -> dict:
        if self.record is not None:
            return self.record
        self._stop.set()
        self.record = self._pipe.recv() if self._pipe.poll(10.0) else {"reports": [], "shown": [], "frames": 0}
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.kill()
        return self.record


def paired_heights(record: dict, max_gap_s: float = 0.3) -> list[tuple[float, int, float, float, float]]:
    """Each report with the truth of the drone nearest to it: (t, look, true height, measured
    height, horizontal error m), heights above the node's camera."""
    cam = np.array(record["camera_ned"])
    shown = record["shown"]
    times = np.array([s[0] for s in shown]) if shown else np.zeros(0)
    out = []
    for t, _tid, _icao, n, e, d, *_ in record["reports"]:
        if not len(times):
            break
        i = int(np.argmin(np.abs(times - t)))
        if abs(times[i] - t) > max_gap_s:
            continue
        best = min(shown[i][1], key=lambda row: math.dist((row[1] - cam[0], row[2] - cam[1], row[3] - cam[2]), (n, e, d)))
        look, tn, te, td = best
        out.append((t, int(look), float(cam[2] - td), float(-d), float(math.hypot(tn - cam[0] - n, te - cam[1] - e))))
    return out


def free_udp_port() -> int:
    """A loopback UDP port nobody holds now (for wiring the node to a listener)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def height_table(pairs, bins_m=(5, 10, 15, 20, 25, 30, 40, 50, 60), tolerance_m: float = 0.5):
    """Rows (true height, reports, median measured, median |error| %, worst |error| %, median horizontal
    error) over the reports whose true height is within tolerance of each bin (the hovers)."""
    rows = []
    for h in bins_m:
        sel = [p for p in pairs if abs(p[2] - h) <= tolerance_m]
        if not sel:
            rows.append((h, 0, None, None, None, None))
            continue
        true = np.array([p[2] for p in sel])
        meas = np.array([p[3] for p in sel])
        err = np.abs(meas - true) / true * 100
        rows.append((h, len(sel), float(np.median(meas)), float(np.median(err)), float(np.max(err)),
                     float(np.median([p[4] for p in sel]))))
    return rows
