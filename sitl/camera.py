"""The simulated downward camera: frames rendered from the true vehicle pose.

It runs in a process of its own, like a camera is a device of its own: it reads the truth that
the fake autopilot publishes, renders the pad, the ground, the obstacles and the shadows (the
vehicle's own too, from its true position) through the true camera model (intrinsics,
distortion, mount), applies the scenario's impairments (lighting changes, blur,
sensor noise, scripted faults (black, white, frozen, garbage, cut-short or slow frames), latency and jitter) and hands the frames over through shared memory.
The companion reads them through the same FrameSource interface as a real camera, and never
sees the truth.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import threading
import time
from collections import deque
from multiprocessing import shared_memory

import cv2
import numpy as np

from companion.camera import CameraModel
from companion.config import CameraConfig, CameraMount, PadConfig
from companion.pads import pad_geometry_of
from companion.sensors.frames import FrameSource

from .harness import SimulatedVehicle, read_truth
from .obstacles import GroundTruthDetections
from .render import SceneRenderer, camera_pose
from .scenario import Scenario, SimCamera as SimCameraConfig

NOISE_BANK_SIZE = 8
SLOTS = 3  # frame buffers in shared memory: the writer never touches the one being read
POLL_S = 0.002
START_TIMEOUT_S = 20.0
MAX_DETECTIONS = 16
DETECTION_FIELDS = 6  # x1, y1, x2, y2, score, label index
DETECTIONS_PER_SLOT = 1 + MAX_DETECTIONS * DETECTION_FIELDS


class CameraSimulator:
    """Renders frames at the camera's rate and releases each once its latency has passed."""

    def __init__(self, truth, pad_ned, pad_heading, camera: CameraModel, mount: CameraMount,
                 pad, cfg: SimCameraConfig, seed: int = 0, scenario: Scenario | None = None):
        self.truth = truth
        self.cfg = cfg
        self.mount = mount
        obstacles = scenario.obstacles if scenario is not None else ()
        world = {"sun": scenario.sun, "ground": scenario.ground, "clouds": scenario.clouds} if scenario is not None else {}
        self.renderer = SceneRenderer(camera, pad, pad_ned, pad_heading, seed=seed, obstacles=obstacles, **world)
        self.ground_truth = GroundTruthDetections(obstacles, scenario.detector, camera.width, camera.height, seed) \
            if scenario is not None else None
        rng = np.random.default_rng(seed + 1)
        shape = (camera.height, camera.width, 3)
        # A bank of noise images, cycled: drawing fresh Gaussian noise per frame costs more than rendering.
        self._noise = [rng.normal(0.0, cfg.noise_sigma, shape).astype(np.int16) for _ in range(NOISE_BANK_SIZE)] \
            if cfg.noise_sigma > 0 else []
        self._period = 1.0 / cfg.fps
        self._next = time.monotonic()
        self._rng = np.random.default_rng(seed + 2)
        self._in_flight: deque = deque()  # (deliver_at, image, capture_time)
        self._last_delivery = 0.0
        self._t0 = None
        self._truth_t0: float | None = None  # the world's time (sun, clouds) counts from the first frame
        self._fault_until: dict[int, float] = {}
        self._last_image: np.ndarray | None = None
        self._last_dets: list = []
        self._slow_factor = 1.0
        self.frames_rendered = 0

    def _fault_now(self, now: float, height: float):
        """The scripted camera fault on now (the first listed, where several are), or None."""
        on = None
        for i, f in enumerate(self.cfg.faults):
            if i not in self._fault_until and height < f.below_height_m:
                self._fault_until[i] = now + f.duration_s
            if on is None and i in self._fault_until and now < self._fault_until[i]:
                on = f
        return on

    def next_frame(self):
        """The next frame due for delivery (blocking): (image, capture time, ground-truth detections)."""
        while True:
            now = time.monotonic()
            if self._in_flight and self._in_flight[0][0] <= now:
                _deliver_at, img, stamp, dets = self._in_flight.popleft()
                return img, stamp, dets
            if now >= self._next:
                self._next = max(self._next + self._period * self._slow_factor, now)
                img, stamp, dets = self._render_now()
                delay = self.cfg.latency_s + self._rng.uniform(-self.cfg.jitter_s, self.cfg.jitter_s)
                # a camera delivers in order, however its delay varies
                deliver_at = max(stamp + max(delay, 0.0), self._last_delivery)
                self._last_delivery = deliver_at
                self._in_flight.append((deliver_at, img, stamp, dets))
                continue
            wake = self._next if not self._in_flight else min(self._next, self._in_flight[0][0])
            time.sleep(max(0.0, wake - time.monotonic()))

    def _render_now(self):
        truth = self.truth()
        stamp = time.monotonic()
        if self._t0 is None:
            self._t0 = stamp
            self._truth_t0 = truth.t
        pose = camera_pose(truth.pos, truth.roll, truth.pitch, truth.yaw, self.mount.offset_frd_m, self.mount.yaw_deg)
        dets = []
        fault = self._fault_now(stamp, -truth.pos[2])
        self._slow_factor = fault.slow_factor if fault is not None and fault.kind == "slow" else 1.0
        shape = (self.renderer.camera.height, self.renderer.camera.width, 3)
        if fault is not None and fault.kind == "freeze" and self._last_image is not None:
            # A stuck driver hands out the same image (noise and all) under a new time stamp.
            return self._last_image, stamp, self._last_dets
        if fault is not None and fault.kind == "garbage":
            img = self._rng.integers(0, 256, shape, dtype=np.uint8)
        elif fault is not None and fault.kind in ("black", "white"):
            img = np.full(shape, 3 if fault.kind == "black" else 250, np.uint8)
        else:
            # The vehicle's shadow is drawn where the vehicle truly is.
            img = self.renderer.render(pose, truth.pad_ned, truth.obstacles, t=truth.t - self._truth_t0,
                                       vehicle=(truth.pos, truth.yaw))
            if self.ground_truth is not None:
                dets = self.ground_truth.frame(truth.obstacles, lambda pts: self._project(pose, pts), self._distort)
        if fault is None or fault.kind != "garbage":
            img = self._impair(img, stamp - self._t0)
        if fault is not None and fault.kind == "truncated":
            cut = int(self._rng.uniform(0.2, 0.8) * shape[0])
            img[cut:] = 128  # what a frame cut short decodes to
            dets = []
        self._last_image, self._last_dets = img, dets
        self.frames_rendered += 1
        return img, stamp, dets

    def _project(self, pose, points_ned: np.ndarray) -> np.ndarray:
        """NED points -> ideal (pinhole, undistorted) pixels of this frame (NaN behind the camera)."""
        cam = (np.asarray(points_ned, float) - pose.position_ned) @ pose.rotation_cam_from_ned.T
        out = np.full((len(cam), 2), np.nan)
        front = cam[:, 2] > 0.05
        if front.any():
            k = self.renderer.camera.matrix
            out[front] = (cam[front, :2] / cam[front, 2:3]) @ k[:2, :2].T + k[:2, 2]
        return out

    def _distort(self, ideal_px: np.ndarray) -> np.ndarray:
        """Ideal pixels -> the pixels where the lens puts them (valid inside the image)."""
        cm = self.renderer.camera
        k = cm.matrix
        norm = (np.asarray(ideal_px, float) - k[:2, 2]) / np.diag(k)[:2]
        rays = np.column_stack([norm, np.ones(len(norm))])
        px, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), k, cm.distortion)
        return px.reshape(-1, 2)

    def _impair(self, img: np.ndarray, t: float) -> np.ndarray:
        cfg = self.cfg
        if cfg.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), cfg.blur_sigma_px)
        light = cfg.lighting
        gain = light.gain_min + (light.gain_max - light.gain_min) * 0.5 * (1 + math.sin(2 * math.pi * t / light.period_s))
        if self._noise or abs(gain - 1.0) > 1e-3:
            noisy = cv2.addWeighted(img, gain, img, 0.0, 0.0, dtype=cv2.CV_16S) if abs(gain - 1) > 1e-3 else img.astype(np.int16)
            if self._noise:
                noisy += self._noise[self.frames_rendered % len(self._noise)]
            img = np.clip(noisy, 0, 255).astype(np.uint8)
        return img


def _camera_main(truth_array, pad_ned, pad_heading, camera_json, mount_json, pad_json, scenario_json,
                 shm_name, header, detections, stop, ready) -> None:
    camera = CameraModel.from_config(CameraConfig.model_validate_json(camera_json))
    scenario = Scenario.model_validate_json(scenario_json)
    sim = CameraSimulator(lambda: read_truth(truth_array), pad_ned, pad_heading, camera,
                          CameraMount.model_validate_json(mount_json),
                          pad_geometry_of(PadConfig.model_validate_json(pad_json)),
                          scenario.camera, scenario.seed, scenario)
    shm = shared_memory.SharedMemory(name=shm_name)
    shape = (SLOTS, camera.height, camera.width, 3)
    frames = np.ndarray(shape, np.uint8, buffer=shm.buf)
    # Started beside the vehicle: render nothing until it has published where it is (time > 0).
    while truth_array[0] <= 0.0 and not stop.is_set():
        time.sleep(POLL_S)
    ready.set()
    seq = 0
    try:
        while not stop.is_set():
            img, stamp, dets = sim.next_frame()
            seq += 1
            slot = seq % SLOTS
            frames[slot] = img
            row = [float(min(len(dets), MAX_DETECTIONS))]
            for d in dets[:MAX_DETECTIONS]:
                row.extend(d)
            base = slot * DETECTIONS_PER_SLOT
            detections[base:base + len(row)] = row
            with header.get_lock():
                header[0], header[1], header[2] = float(seq), stamp, float(slot)
    finally:
        del frames
        shm.close()


class SimulatedCamera:
    """The camera process and, for the companion, its frame source."""

    def __init__(self, vehicle: SimulatedVehicle, camera: CameraConfig, mount: CameraMount,
                 pad: PadConfig, scenario: Scenario):
        ctx = mp.get_context("spawn")
        self.detection_labels = GroundTruthDetections(scenario.obstacles, scenario.detector, 1, 1, 0).labels
        self._detections = ctx.Array("d", SLOTS * DETECTIONS_PER_SLOT, lock=False)
        w, h = camera.image_size
        self.shape = (SLOTS, h, w, 3)
        self._shm = shared_memory.SharedMemory(create=True, size=int(np.prod(self.shape)))
        self._header = ctx.Array("d", 3)
        self._stop = ctx.Event()
        self._ready = ctx.Event()
        self._proc = ctx.Process(
            target=_camera_main, name="sim-camera", daemon=True,
            args=(vehicle.truth_array, vehicle.pad_ned.tolist(), vehicle.pad_heading, camera.model_dump_json(),
                  mount.model_dump_json(), pad.model_dump_json(), scenario.model_dump_json(),
                  self._shm.name, self._header, self._detections, self._stop, self._ready),
        )
        self.frames = SharedMemoryFrames(self)

    def start(self) -> SimulatedCamera:
        return self.launch().wait_started()

    def launch(self) -> SimulatedCamera:
        """Start the process without waiting for it; it may start before the vehicle has."""
        self._proc.start()
        return self

    def wait_started(self) -> SimulatedCamera:
        """Until the camera renders: set up, and the vehicle's truth published."""
        if not self._ready.wait(START_TIMEOUT_S):
            self._proc.kill()
            raise RuntimeError("simulated camera did not start")
        return self

    def stop(self) -> None:
        self._stop.set()
        self._proc.join(timeout=3.0)
        if self._proc.is_alive():
            self._proc.kill()
        self._shm.close()
        self._shm.unlink()

    def latest(self, after_seq: int):
        """(image copy, capture time, seq, ground-truth detections) of the newest frame after
        after_seq, or None."""
        with self._header.get_lock():
            seq, stamp, slot = self._header[:]
        if seq <= after_seq:
            return None
        view = np.ndarray(self.shape, np.uint8, buffer=self._shm.buf)
        img = view[int(slot)].copy()
        del view
        base = int(slot) * DETECTIONS_PER_SLOT
        n = int(self._detections[base])
        flat = self._detections[base + 1:base + 1 + n * DETECTION_FIELDS]
        dets = [tuple(flat[i * DETECTION_FIELDS:(i + 1) * DETECTION_FIELDS]) for i in range(n)]
        return img, stamp, int(seq), dets

    @property
    def pid(self) -> int:
        return self._proc.pid

    @property
    def alive(self) -> bool:
        return self._proc.is_alive()


class SharedMemoryFrames(FrameSource):
    """Frames from the simulated camera process (the companion's side of the camera)."""

    name = "sim-camera"

    def __init__(self, camera: SimulatedCamera):
        super().__init__()
        self._camera = camera
        self._last_seq = 0
        self._truth_lock = threading.Lock()
        self._truth_by_stamp: deque = deque(maxlen=32)  # (capture time, ground-truth detections)

    def ground_truth(self, stamp: float):
        with self._truth_lock:
            for t, dets in reversed(self._truth_by_stamp):
                if t == stamp:
                    return dets
        return None

    def _capture(self):
        while not self._stop.is_set():
            got = self._camera.latest(self._last_seq)
            if got is not None:
                img, stamp, self._last_seq, dets = got
                with self._truth_lock:
                    self._truth_by_stamp.append((stamp, dets))
                return img, stamp
            if not self._camera.alive:
                raise RuntimeError("the simulated camera process died")
            time.sleep(POLL_S)
        return None


class GroundTruthObstacleDetector:
    """The simulator's obstacle detector (mission safety.obstacles.source: ground_truth): the
    true boxes of each frame, with the scenario's misses and false alarms. It tests the safety
    logic apart from any model; the companion's only view of the truth is these boxes."""

    def __init__(self, camera: SimulatedCamera, wanted: set[str] | None = None):
        self.frames = camera.frames
        self.labels = camera.detection_labels
        self.wanted = wanted

    def detect(self, image: np.ndarray, timestamp: float | None = None):
        from companion.perception.onnx_models import Detection

        dets = self.frames.ground_truth(timestamp) or []
        out = []
        for x1, y1, x2, y2, score, label in dets:
            name = self.labels[int(label)]
            if self.wanted is None or name in self.wanted:
                out.append(Detection((x1, y1, x2, y2), score, int(label), name))
        return out
