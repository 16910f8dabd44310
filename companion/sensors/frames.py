"""Frame sources: anything that yields (image, capture time).

A real camera, a video file, an RTSP stream or GStreamer pipeline (all through OpenCV's
VideoCapture) and the simulator's renderer implement the same interface, so the landing
code cannot tell them apart. Capture runs in its own thread and keeps only the newest frame:
a landing controller wants the latest view, never a backlog.

A frame that repeats the one before it, pixel for pixel on a sparse grid, is not delivered: a
real sensor's noise makes every frame differ, so a repeat is a stuck driver or a frozen pipeline
handing out old content under a new time stamp, which would make the pad seem to ride along
with the vehicle. Perception then sees no new frame, as with a camera that stopped.
"""

from __future__ import annotations

import asyncio
import logging
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import CompanionError

log = logging.getLogger(__name__)

REPEAT_GRID_PX = 16  # the repeat check compares every 16th pixel of every 16th row
REPEATS_WARNED = 3  # consecutive repeats before the log says the camera is stuck


@dataclass(frozen=True)
class Frame:
    image: np.ndarray  # HxWx3 BGR uint8
    timestamp: float  # capture time, time.monotonic() seconds
    seq: int
    arrival: float  # when the frame reached the companion


class FrameSourceError(CompanionError):
    exit_code = 4


class FrameSource:
    """Base: a capture thread filling a one-frame mailbox; `next_frame` awaits a newer one."""

    name = "frames"

    def __init__(self) -> None:
        self._latest: Frame | None = None
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._seq = 0
        self.repeated = 0  # frames not delivered: the same as the one before (a stuck camera)
        self._last_sample: bytes | None = None
        self._repeat_run = 0
        # Called with every new frame, in the capture thread (a video recorder); must be quick.
        self.tap = None

    # Subclasses implement: open, capture one frame (blocking; returns image and capture time), close.
    def _open(self) -> None: ...

    def _capture(self) -> tuple[np.ndarray, float] | None:
        raise NotImplementedError

    def _close(self) -> None: ...

    def start(self) -> None:
        self._open()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-capture", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                got = self._capture()
                if got is None:
                    continue
                image, stamp = got
                if self._repeats_last(image):
                    continue
                with self._cond:
                    self._seq += 1
                    self._latest = Frame(image, stamp, self._seq, time.monotonic())
                    self._cond.notify_all()
                if self.tap is not None:
                    self.tap(self._latest)
        except BaseException as exc:  # reported to the consumer, never swallowed
            log.exception("frame source %s failed", self.name)
            with self._cond:
                self._error = exc
                self._cond.notify_all()

    def _repeats_last(self, image: np.ndarray) -> bool:
        sample = np.ascontiguousarray(image[::REPEAT_GRID_PX, ::REPEAT_GRID_PX]).tobytes()
        if sample != self._last_sample:
            if self._repeat_run >= REPEATS_WARNED:
                log.warning("camera '%s' moves again after %d repeated frames", self.name, self._repeat_run)
            self._last_sample, self._repeat_run = sample, 0
            return False
        self.repeated += 1
        self._repeat_run += 1
        if self._repeat_run == REPEATS_WARNED:
            log.warning("camera '%s' repeats the same frame (stuck): its frames are not used until it moves", self.name)
        return True

    def wait_newer(self, after_seq: int, timeout: float) -> Frame | None:
        """next_frame, blocking the calling thread: for a caller outside the event loop."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                # The last frame before a failure (a file's end, a device lost) is still delivered.
                if self._latest is not None and self._latest.seq > after_seq:
                    return self._latest
                if self._error is not None:
                    raise FrameSourceError(f"camera '{self.name}' failed: {self._error}")
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)

    async def next_frame(self, after_seq: int, timeout: float = 0.5) -> Frame | None:
        """The newest frame with seq > after_seq, or None if none came within timeout."""
        return await asyncio.to_thread(self.wait_newer, after_seq, timeout)


class VideoCaptureSource(FrameSource):
    """OpenCV VideoCapture: a device index ("0"), a file, an RTSP URL or a GStreamer pipeline."""

    def __init__(self, spec: str, latency_s: float = 0.0) -> None:
        super().__init__()
        self.spec = spec
        # VideoCapture gives no exposure time: the configured fixed latency stands in for it.
        self.latency_s = latency_s
        self.name = f"videocapture:{spec}"
        self._cap = None

    def _open(self) -> None:
        import cv2

        source = int(self.spec) if self.spec.isdigit() else self.spec
        backend = cv2.CAP_GSTREAMER if "!" in self.spec else cv2.CAP_ANY
        self._cap = cv2.VideoCapture(source, backend)
        if not self._cap.isOpened():
            raise FrameSourceError(f"camera '{self.spec}': cannot open (device, file or pipeline)")

    def _capture(self):
        ok, image = self._cap.read()
        stamp = time.monotonic() - self.latency_s
        if not ok:
            raise FrameSourceError(f"camera '{self.spec}': no frame (end of stream or device lost)")
        if image.ndim != 3 or image.shape[2] != 3:
            raise FrameSourceError(f"camera '{self.spec}': expected a BGR frame, got shape {image.shape}")
        return image, stamp

    def _close(self) -> None:
        if self._cap is not None:
            self._cap.release()

    def probe(self, timeout_s: float = 4.0) -> str | None:
        """Open the source and read one frame, then let it go: None, or what is wrong with it
        (checked before anything is sent to a vehicle)."""
        import cv2

        if self.spec.lstrip("-").isdigit() and int(self.spec) < 0:
            return "a device index must be 0 or more"
        source = int(self.spec) if self.spec.isdigit() else self.spec
        if isinstance(source, str) and "://" not in source and "!" not in source and not Path(source).exists():
            return "no such device or video file"
        backend = cv2.CAP_GSTREAMER if "!" in self.spec else cv2.CAP_ANY
        ms = int(timeout_s * 1000)
        # OpenCV and FFmpeg print their own complaints on stderr: the answer is ours to give, in one line.
        saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 2)
        try:
            cap = cv2.VideoCapture(source, backend, [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, ms])
            return self._probe_read(cap)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            os.close(devnull)

    @staticmethod
    def _probe_read(cap) -> str | None:
        try:
            if not cap.isOpened():
                return "cannot open it (device, file, stream or pipeline)"
            ok, image = cap.read()
            if not ok or image is None:
                return "opened, but no frame could be read"
            if image.ndim != 3 or image.shape[2] != 3:
                return f"expected colour (BGR) frames, got shape {image.shape}"
            return None
        finally:
            cap.release()


class VideoRecorder:
    """Writes the frames a source delivers to a video file, with their capture times beside it
    (VIDEO.csv: frame index, capture time), in a thread of its own; a frame that would make
    the landing wait is dropped and counted, never queued without bound."""

    QUEUE_FRAMES = 30

    def __init__(self, path, fps: float = 30.0):
        import queue
        from pathlib import Path

        self.path = Path(path)
        self.fps = fps
        self.dropped = 0
        self.written = 0
        self._queue: queue.Queue = queue.Queue(self.QUEUE_FRAMES)
        self._thread = threading.Thread(target=self._run, name="video-recorder", daemon=True)
        self._thread.start()

    def __call__(self, frame: Frame) -> None:
        import queue

        try:
            self._queue.put_nowait(frame)
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        import cv2

        writer, times = None, open(self.path.with_suffix(".csv"), "w", encoding="utf-8")
        times.write("frame,capture_t\n")
        try:
            while True:
                frame = self._queue.get()
                if frame is None:
                    break
                if writer is None:
                    h, w = frame.image.shape[:2]
                    writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
                writer.write(frame.image)
                times.write(f"{self.written},{frame.timestamp:.6f}\n")
                self.written += 1
        finally:
            times.close()
            if writer is not None:
                writer.release()

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=10.0)
        if self.dropped:
            log.warning("video record %s: %d frames dropped (the writer could not keep up)", self.path, self.dropped)
