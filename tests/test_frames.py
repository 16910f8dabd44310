import asyncio

import cv2
import numpy as np
import pytest

from companion.sensors.frames import FrameSource, FrameSourceError, VideoCaptureSource


def test_video_file_frames_arrive_in_order_with_capture_times(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (160, 120))
    for i in range(10):
        writer.write(np.full((120, 160, 3), i * 20, np.uint8))
    writer.release()

    async def read():
        src = VideoCaptureSource(str(path))
        src.start()
        frames, seq = [], 0
        try:
            while True:
                f = await src.next_frame(seq, timeout=1.0)
                if f is None:
                    break
                frames.append(f)
                seq = f.seq
        except FrameSourceError as exc:
            return frames, exc
        finally:
            src.stop()
        return frames, None

    frames, err = asyncio.run(read())
    assert frames and all(a.timestamp <= b.timestamp for a, b in zip(frames, frames[1:]))
    assert frames[0].image.shape == (120, 160, 3)
    # The end of the file is reported, not silently turned into "no pad".
    assert err is not None and "end of stream" in str(err)


def test_missing_camera_is_a_clear_error(tmp_path):
    src = VideoCaptureSource(str(tmp_path / "none.avi"))
    with pytest.raises(FrameSourceError, match="cannot open"):
        src.start()


def test_a_camera_repeating_its_last_frame_is_not_followed():
    # A stuck driver: frames 3-7 are frame 2 again under new time stamps; then the camera moves on.
    noisy = np.random.default_rng(0).integers(0, 256, (10, 120, 160, 3), dtype=np.uint8)
    script = [noisy[0], noisy[1], noisy[2]] + [noisy[2].copy() for _ in range(5)] + [noisy[8], noisy[9]]

    class Scripted(FrameSource):
        def __init__(self):
            super().__init__()
            self.left = list(script)

        def _capture(self):
            if not self.left:
                raise EOFError("end of script")
            return self.left.pop(0), float(len(script) - len(self.left))

    src = Scripted()
    delivered = []
    src.tap = lambda frame: delivered.append(frame.timestamp)  # every frame handed to perception
    src.start()
    with pytest.raises(FrameSourceError, match="end of script"):
        src.wait_newer(10**9, timeout=5.0)  # until the script's end
    src.stop()
    assert delivered == [1.0, 2.0, 3.0, 9.0, 10.0] and src.repeated == 5
