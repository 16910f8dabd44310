"""Perception pipeline: frame -> pad observation -> NED measurement -> target estimate.

Runs as its own asyncio task beside the state machine; detection runs in a worker thread
(OpenCV releases the GIL), so the control loop keeps its rate whatever a frame costs.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time

import numpy as np

from .config import CameraMount
from .estimation.target import PadMeasurement, TargetEstimate, TargetEstimator, measurement_from_observation
from .estimation.vehicle_state import StateHistory
from .geometry import camera_rotation_in_body, rot_ned_from_body
from .perception.pad import PadDetector, PadObservation
from .sensors.frames import FrameSource

log = logging.getLogger(__name__)

FRAME_WAIT_S = 0.5


class PerceptionPipeline:
    def __init__(self, frames: FrameSource, detector: PadDetector, history: StateHistory, mount: CameraMount):
        self.frames = frames
        self.detector = detector
        self.history = history
        self.mount = mount
        self.estimator = TargetEstimator()
        self.last_frame_t = -math.inf
        self.last_observation: PadObservation | None = None
        self.last_measurement: PadMeasurement | None = None
        self.frames_processed = 0
        self.detections = 0
        self.error: BaseException | None = None
        self._task: asyncio.Task | None = None
        self._r_bc = camera_rotation_in_body(mount.yaw_deg)
        self._lock = threading.Lock()  # detection thread writes, control loop reads

    @property
    def estimate(self) -> TargetEstimate | None:
        with self._lock:
            return self.estimator.estimate()

    def start(self) -> None:
        self.frames.start()
        self._task = asyncio.ensure_future(self._run())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except BaseException:
                pass
        self.frames.stop()

    def _gravity_in_camera(self, pose) -> np.ndarray:
        r_nb = rot_ned_from_body(pose.roll, pose.pitch, pose.yaw)
        return (r_nb @ self._r_bc).T @ np.array([0.0, 0.0, 1.0])

    def process(self, image: np.ndarray, stamp: float) -> PadObservation | None:
        """One frame through detection and estimation (runs in a worker thread)."""
        pose = self.history.pose_at(stamp)
        gravity = self._gravity_in_camera(pose) if pose is not None else None
        obs = self.detector.detect(image, stamp, gravity)
        self.frames_processed += 1
        if obs is None or pose is None:
            return obs
        m = measurement_from_observation(obs, pose, self.mount)
        with self._lock:
            self.last_observation = obs
            self.last_measurement = m
            self.detections += 1
            self.estimator.add(m)
        return obs

    async def _run(self) -> None:
        seq = 0
        try:
            while True:
                frame = await self.frames.next_frame(seq, FRAME_WAIT_S)
                if frame is None:
                    continue  # a stalled camera shows as an old last_frame_t
                seq = frame.seq
                self.last_frame_t = frame.timestamp
                await asyncio.to_thread(self.process, frame.image, frame.timestamp)
        except asyncio.CancelledError:
            raise
        except BaseException as exc:
            log.exception("perception failed")
            self.error = exc

    def frame_age(self) -> float:
        return time.monotonic() - self.last_frame_t
