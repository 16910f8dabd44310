"""`companion replay`: the perception on a recorded flight, frame by frame, without a vehicle.

Input: a video file or a folder of images; capture times from VIDEO.csv beside a video (as
`companion sim --record-video` and `companion run --record-video` write it), else from the
video's frame rate. Each frame goes through the mission's pad detector (pose, offsets, heading),
the pad surface check (occlusion) and the obstacle detector; an obstacle box over the pad's box
(grown by the safety margin) or a covered pad raises a hold alert, as the landing would (in the
image: a replay has no vehicle pose to put things on the ground). Output: an annotated video
(boxes, pad axes, offsets, obstacles, covered cells, alerts; the safety-aware landing paper's Fig. 11) and a CSV with
one row per frame.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .camera import CameraModel
from .config import LoadedMission
from .errors import CompanionError
from .estimation.obstacle_tracks import CONFIRM_WINDOW_S
from .geometry import wrap_pi
from .safety.occlusion import CELLS_PER_SIDE
from .safety.overlap import boxes_overlap

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
GREEN, RED, YELLOW, WHITE = (60, 200, 60), (40, 40, 230), (40, 220, 240), (255, 255, 255)


class ReplayInputError(CompanionError):
    exit_code = 2


@dataclass
class ReplayRow:
    frame: int
    t: float
    pad_found: bool
    markers: str
    x_m: float | None  # pad centre in the camera frame: right, down, forward
    y_m: float | None
    z_m: float | None
    heading_deg: float | None  # pad heading relative to the image's up direction
    reprojection_px: float | None
    covered_fraction: float | None
    obstacles: str
    alert: str


def frames_of(source: Path):
    """(index, capture time, image) of every frame of a video or an image folder."""
    source = Path(source)
    if source.is_dir():
        files = sorted(p for p in source.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise ReplayInputError(f"{source}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
        times = _times(source / "frames.csv", len(files), 30.0)
        for i, path in enumerate(files):
            img = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if img is None:
                raise ReplayInputError(f"{path}: not a readable image")
            yield i, times[i], img
        return
    if not source.is_file():
        raise ReplayInputError(f"{source}: no such video file or image folder")
    cap = cv2.VideoCapture(str(source))
    if not cap.isOpened():
        raise ReplayInputError(f"{source}: not a video OpenCV can read")
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    times = _times(source.with_suffix(".csv"), count, cap.get(cv2.CAP_PROP_FPS) or 30.0)
    i = 0
    try:
        while True:
            ok, img = cap.read()
            if not ok:
                break
            yield i, times[i] if i < len(times) else i / 30.0, img
            i += 1
    finally:
        cap.release()


def frame_count(source: Path) -> int | None:
    source = Path(source)
    if source.is_dir():
        return sum(1 for p in source.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    cap = cv2.VideoCapture(str(source))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
    cap.release()
    return n or None


def _times(csv_path: Path, count: int, fps: float) -> list[float]:
    if csv_path.is_file():
        with open(csv_path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        try:
            times = [float(r["capture_t"]) for r in rows]
        except (KeyError, ValueError) as exc:
            raise ReplayInputError(f"{csv_path}: expected columns frame,capture_t ({exc})") from None
        return [t - times[0] for t in times] if times else []
    return [i / fps for i in range(max(count, 0))]


class Replayer:
    def __init__(self, loaded: LoadedMission, obstacle_detector=None):
        from .daemon import make_pad_detector, pad_geometry
        from .safety.occlusion import PadSurfaceCheck

        self.loaded = loaded
        self.camera = CameraModel.from_config(loaded.camera)
        self.pad_detector = make_pad_detector(loaded)
        self.surface = PadSurfaceCheck(pad_geometry(loaded), self.camera)
        self.obstacles = obstacle_detector
        self.safety = loaded.mission.safety
        self.pad_size = pad_geometry(loaded).size_m
        self._covered_since: float | None = None
        self._over_pad: list[tuple[float, str]] = []

    def process(self, index: int, t: float, image: np.ndarray) -> tuple[ReplayRow, np.ndarray]:
        if image.shape[1] != self.camera.width or image.shape[0] != self.camera.height:
            raise ReplayInputError(f"frame {index}: {image.shape[1]}x{image.shape[0]} pixels, but the mission's camera "
                                   f"is calibrated at {self.camera.width}x{self.camera.height}")
        obs = self.pad_detector.detect(image, t)
        surface = self.surface.check(image, obs) if obs is not None else None
        dets = self.obstacles.detect(image, t) if self.obstacles is not None else []
        alert = self._alert(t, obs, surface, dets)
        heading = None
        if obs is not None:
            x_axis = obs.rotation_cam_from_pad[:, 0]  # the pad's heading in the camera frame
            heading = math.degrees(wrap_pi(math.atan2(x_axis[0], -x_axis[1])))
        row = ReplayRow(
            frame=index, t=round(t, 4), pad_found=obs is not None,
            markers=" ".join(map(str, obs.features_seen)) if obs is not None else "",
            x_m=None if obs is None else round(float(obs.translation_cam_m[0]), 4),
            y_m=None if obs is None else round(float(obs.translation_cam_m[1]), 4),
            z_m=None if obs is None else round(float(obs.translation_cam_m[2]), 4),
            heading_deg=None if heading is None else round(heading, 2),
            reprojection_px=None if obs is None else round(obs.reprojection_error_px, 3),
            covered_fraction=None if surface is None or not surface.judged else round(surface.covered_fraction, 3),
            obstacles=" ".join(f"{d.label}:{d.score:.2f}" for d in dets),
            alert=alert,
        )
        return row, self._draw(image, obs, surface, dets, row)

    def _alert(self, t, obs, surface, dets) -> str:
        if surface is not None and surface.judged and surface.covered_fraction >= self.safety.occlusion_fraction:
            self._covered_since = t if self._covered_since is None else self._covered_since
        elif surface is not None and surface.judged:
            self._covered_since = None
        over = []
        if obs is not None:
            margin_px = self.safety.margin_m * self.camera.fx / max(obs.range_m, 0.1)
            over = [d for d in dets if boxes_overlap(obs.box_px, d.box, margin_px)]
        # As in the landing, one detection is not an obstacle: it takes confirm_detections frames
        # with one over the pad within the tracker's confirmation window.
        self._over_pad = [h for h in self._over_pad if t - h[0] <= CONFIRM_WINDOW_S] + ([(t, over[0].label)] if over else [])
        if over and len(self._over_pad) >= self.safety.confirm_detections:
            return f"HOLD: {over[0].label} over the pad"
        if self._covered_since is not None and t - self._covered_since >= self.safety.occlusion_confirm_s:
            return f"HOLD: pad occluded ({100 * surface.covered_fraction:.0f}% covered)"
        return ""

    def _draw(self, image, obs, surface, dets, row: ReplayRow) -> np.ndarray:
        out = image.copy()
        cam = self.camera
        if obs is not None:
            x1, y1, x2, y2 = (int(round(v)) for v in obs.box_px)
            cv2.rectangle(out, (x1, y1), (x2, y2), GREEN, 2)
            rvec, _ = cv2.Rodrigues(obs.rotation_cam_from_pad)
            cv2.drawFrameAxes(out, cam.matrix, cam.distortion, rvec, obs.translation_cam_m, 0.4 * self.pad_size, 3)
            if surface is not None and surface.cells_covered:
                self._draw_cells(out, obs, surface.covered_mask)
            text = (f"pad x {row.x_m:+.2f} y {row.y_m:+.2f} z {row.z_m:.2f} m  heading {row.heading_deg:+.1f} deg  "
                    f"markers {row.markers}")
        else:
            text = "pad not found"
        for d in dets:
            x1, y1, x2, y2 = (int(round(v)) for v in d.box)
            cv2.rectangle(out, (x1, y1), (x2, y2), YELLOW, 2)
            cv2.putText(out, f"{d.label} {d.score:.2f}", (x1, max(y1 - 6, 12)), cv2.FONT_HERSHEY_SIMPLEX, 0.6, YELLOW, 2)
        cv2.putText(out, f"{row.frame:5d}  t {row.t:7.2f} s  {text}", (12, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.7, WHITE, 2)
        if row.alert:
            cv2.rectangle(out, (0, out.shape[0] - 50), (out.shape[1], out.shape[0]), RED, -1)
            cv2.putText(out, row.alert, (12, out.shape[0] - 16), cv2.FONT_HERSHEY_SIMPLEX, 0.9, WHITE, 2)
        return out

    def _draw_cells(self, out, obs, mask) -> None:
        n = CELLS_PER_SIDE
        half = self.pad_size / 2
        step = self.pad_size / n
        rvec, _ = cv2.Rodrigues(obs.rotation_cam_from_pad)
        for r, c in zip(*np.nonzero(mask)):
            x0, y0 = half - r * step, -half + c * step  # row 0 at the pad's +x edge
            corners = np.array([[x0, y0, 0], [x0, y0 + step, 0], [x0 - step, y0 + step, 0], [x0 - step, y0, 0]], float)
            px, _ = cv2.projectPoints(corners, rvec, obs.translation_cam_m, self.camera.matrix, self.camera.distortion)
            cv2.polylines(out, [px.reshape(-1, 2).astype(np.int32)], True, RED, 2)


def replay(source: Path, loaded: LoadedMission, out_dir: Path, obstacle_detector=None, progress=None) -> dict:
    """Run the perception over every frame; write annotated.mp4 and frames.csv into out_dir."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rep = Replayer(loaded, obstacle_detector)
    writer = None
    rows = 0
    found = 0
    alerts = 0
    fps = 30.0
    with open(out_dir / "frames.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=list(ReplayRow.__dataclass_fields__))
        w.writeheader()
        try:
            for index, t, image in frames_of(source):
                row, drawn = rep.process(index, t, image)
                if writer is None:
                    h, wd = drawn.shape[:2]
                    writer = cv2.VideoWriter(str(out_dir / "annotated.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), fps, (wd, h))
                writer.write(drawn)
                w.writerow(row.__dict__)
                rows += 1
                found += row.pad_found
                alerts += bool(row.alert)
                if progress is not None:
                    progress(row)
        finally:
            if writer is not None:
                writer.release()
    if rows == 0:
        raise ReplayInputError(f"{source}: no frames")
    return {"frames": rows, "pad_found": found, "alert_frames": alerts, "video": str(out_dir / "annotated.mp4"),
            "csv": str(out_dir / "frames.csv")}
