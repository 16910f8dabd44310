"""The simulated downward camera: a frame source rendered from the true vehicle pose.

It reads the truth that the fake autopilot publishes, renders the pad and ground through the
true camera model (intrinsics, distortion, mount), and applies the scenario's impairments:
lighting changes, blur, sensor noise and blackouts. The companion receives its frames through
the same FrameSource interface as a real camera.
"""

from __future__ import annotations

import math
import time
from collections import deque

import cv2
import numpy as np

from companion.camera import CameraModel
from companion.config import CameraMount
from companion.pads import ArucoPadGeometry
from companion.sensors.frames import FrameSource

from .harness import SimulatedVehicle
from .render import SceneRenderer, camera_pose
from .scenario import SimCamera as SimCameraConfig

NOISE_BANK_SIZE = 8


class SimulatedCamera(FrameSource):
    name = "sim-camera"

    def __init__(self, vehicle: SimulatedVehicle, camera: CameraModel, mount: CameraMount,
                 pad: ArucoPadGeometry, cfg: SimCameraConfig, seed: int = 0):
        super().__init__()
        self.vehicle = vehicle
        self.cfg = cfg
        self.mount = mount
        self.renderer = SceneRenderer(camera, pad, vehicle.pad_ned, vehicle.pad_heading, seed=seed)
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
        self._blackout_until: dict[int, float] = {}
        self.frames_rendered = 0

    def _blacked_out(self, now: float, height: float) -> bool:
        for i, b in enumerate(self.cfg.blackouts):
            if i not in self._blackout_until and height < b.below_height_m:
                self._blackout_until[i] = now + b.duration_s
            if i in self._blackout_until and now < self._blackout_until[i]:
                return True
        return False

    def _capture(self):
        """Renders a frame at each capture tick, and hands frames out once their latency has passed."""
        while True:
            now = time.monotonic()
            if self._in_flight and self._in_flight[0][0] <= now:
                _deliver_at, img, stamp = self._in_flight.popleft()
                return img, stamp
            if now >= self._next:
                self._next = max(self._next + self._period, now)
                img, stamp = self._render_now()
                delay = self.cfg.latency_s + self._rng.uniform(-self.cfg.jitter_s, self.cfg.jitter_s)
                # a camera delivers in order, however its delay varies
                deliver_at = max(stamp + max(delay, 0.0), self._last_delivery)
                self._last_delivery = deliver_at
                self._in_flight.append((deliver_at, img, stamp))
                continue
            wake = self._next if not self._in_flight else min(self._next, self._in_flight[0][0])
            time.sleep(max(0.0, wake - time.monotonic()))

    def _render_now(self):
        truth = self.vehicle.truth()
        stamp = time.monotonic()
        if self._t0 is None:
            self._t0 = stamp
        pose = camera_pose(truth.pos, truth.roll, truth.pitch, truth.yaw, self.mount.offset_frd_m, self.mount.yaw_deg)
        if self._blacked_out(stamp, -truth.pos[2]):
            img = np.full((self.renderer.camera.height, self.renderer.camera.width, 3), 3, np.uint8)
        else:
            img = self.renderer.render(pose, truth.pad_ned)
        img = self._impair(img, stamp - self._t0)
        self.frames_rendered += 1
        return img, stamp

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
