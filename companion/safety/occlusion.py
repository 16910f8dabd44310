"""Is something lying on the pad? Compare the pad surface seen with the pad as printed.

With the pad's pose known from this frame, a grid of cells over the pad is projected into the
(distorted) image and sampled; the printed pad (the same drawing that `make-pad` prints) is
sampled on the same grid. A gain and offset fitted over the whole pad absorb lighting; a cell
whose samples differ from the fitted drawing by much more than the image noise is covered. A
box, a bag, a person: anything on the pad shows, whether or not a detector knows its class.
Cells that are off the image, or too small in the image to judge, are left out.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import CameraModel
from ..perception.pad import PadObservation

CELLS_PER_SIDE = 12
SAMPLES_PER_CELL = 5
# A cell is judged only if it spans at least this many image pixels.
MIN_CELL_PX = 8.0
# Mean absolute difference from the drawing, as a fraction of the black-to-white contrast.
CELL_DIFFERENCE_THRESHOLD = 0.28
MIN_CONTRAST_GREY = 25.0  # below this black-white difference the frame is too dark to judge
TEMPLATE_PX_PER_CELL = 24
# Where the pose is off (a wrong detection, a wrong PnP solution, a camera drawn from another
# pose), the drawing lands on the wrong pixels and nearly every cell differs: that is no
# evidence about the pad, not a pad 100 % covered. An object on the pad leaves the rest of it
# matching the drawing: over the best-fitting three quarters of the samples, the seen and
# printed pad still correlate strongly. Below this, the look is not judged.
MIN_REGISTRATION_CORRELATION = 0.6
# A shadow on the pad (the vehicle's own, a person's beside it, a cloud's) darkens the print
# without changing it: black and white alike, by one factor, down to the light the sky still
# gives (a tenth to a fifth of the sun's on a clear day, 0.35-0.5 in a camera's gamma-encoded
# pixel values: darker than that is something on the pad); a sunlit patch on a pad otherwise in shade
# brightens it the same way. So each cell may show the drawing at two light levels, its samples
# each at one of them (a shadow's edge is sharp): 1, and the level its white samples show when it
# is not 1. What that cannot explain (a pattern that is not the print's, something darker than any
# shadow, a light level that changes the white's colour) is covered.
MIN_SHADE_FACTOR = 0.35
SHADED_BEYOND = 0.15  # a white sample this far from the fitted white (as a ratio) is in other light
# A shadow lit by the sky turns white slightly blue (by ~0.05 in chromaticity); a brown box, a
# coloured sheet, clothing change it by 0.1-0.3. A grey object is told from a shadow only where it
# hides the print's pattern (a limit, stated in docs/safety.md). A mono camera gives no colour:
# there the light level is accepted on brightness alone.
MAX_SHADOW_CHROMA_SHIFT = 0.08
SHADE_NEIGHBOURS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)
MIN_WHITE_SAMPLES = 4  # per cell, to judge its colour


@dataclass(frozen=True)
class PadSurfaceReport:
    t: float
    cells_judged: int
    cells_covered: int
    contrast_grey: float
    covered_mask: np.ndarray  # (CELLS, CELLS) bool, pad frame rows from +x (heading) down
    misregistered: bool = False  # the drawing did not fit the image: the pose is off (not judged)

    @property
    def judged(self) -> bool:
        return self.cells_judged > 0

    @property
    def covered_fraction(self) -> float:
        return self.cells_covered / self.cells_judged if self.cells_judged else 0.0


class PadSurfaceCheck:
    def __init__(self, pad_geometry, camera: CameraModel):
        """pad_geometry: anything with size_m and draw(px_per_m) -> grey image (top = +x)."""
        self.camera = camera
        self.size_m = pad_geometry.size_m
        n, k = CELLS_PER_SIDE, SAMPLES_PER_CELL
        side_px = n * TEMPLATE_PX_PER_CELL
        drawing = pad_geometry.draw(side_px / self.size_m).astype(np.float32) / 255.0
        drawing = cv2.resize(drawing, (side_px, side_px), interpolation=cv2.INTER_AREA)
        # Sample points: cell (row, col) sample (i, j); row 0 at the pad's +x edge, col 0 at -y.
        frac = (np.arange(n * k) + 0.5) / (n * k)
        col_f, row_f = np.meshgrid(frac, frac)
        x = (0.5 - row_f) * self.size_m
        y = (col_f - 0.5) * self.size_m
        self._points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
        # Each sample of the drawing is the mean over its own footprint (the camera averages too).
        small = cv2.resize(drawing, (n * k, n * k), interpolation=cv2.INTER_AREA)
        self._template = small.ravel()

    def check(self, image: np.ndarray, obs: PadObservation) -> PadSurfaceReport:
        n, k = CELLS_PER_SIDE, SAMPLES_PER_CELL
        empty = PadSurfaceReport(obs.timestamp, 0, 0, 0.0, np.zeros((n, n), bool))
        rvec, _ = cv2.Rodrigues(obs.rotation_cam_from_pad)
        proj, _ = cv2.projectPoints(self._points, rvec, obs.translation_cam_m, self.camera.matrix, self.camera.distortion)
        proj = proj.reshape(n * k, n * k, 2)
        cell_px = np.linalg.norm(proj[k:, :, :] - proj[:-k, :, :], axis=2).mean() if n > 1 else 0.0
        if cell_px < MIN_CELL_PX:
            return empty
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        h, w = gray.shape
        # Blur to the sample spacing so each sample averages its footprint, as the template does.
        spacing_px = cell_px / k
        if spacing_px > 1.5:
            gray = cv2.GaussianBlur(gray, (0, 0), 0.5 * spacing_px)
        mx = proj[..., 0].astype(np.float32)
        my = proj[..., 1].astype(np.float32)
        seen = cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0).astype(np.float32)
        colour = None if image.ndim == 2 else \
            cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0).astype(np.float32)
        inside = (mx >= 1) & (mx < w - 2) & (my >= 1) & (my < h - 2)
        cells_inside = inside.reshape(n, k, n, k).all(axis=(1, 3))
        if not cells_inside.any():
            return empty
        mask = np.repeat(np.repeat(cells_inside, k, axis=0), k, axis=1).ravel()
        obs_v, tpl_v = seen.ravel()[mask], self._template[mask]
        fit = self._fit(tpl_v, obs_v)
        if fit is None:
            return empty  # only white (or only black) in view: nothing to calibrate against
        gain, offset, keep = fit
        if np.corrcoef(tpl_v[keep], obs_v[keep])[0, 1] < MIN_REGISTRATION_CORRELATION:
            return PadSurfaceReport(obs.timestamp, 0, 0, float(gain), np.zeros((n, n), bool), misregistered=True)
        contrast = float(gain)  # grey levels from black to white
        if contrast < MIN_CONTRAST_GREY:
            return PadSurfaceReport(obs.timestamp, 0, 0, contrast, np.zeros((n, n), bool))
        expected = gain * self._template + offset
        level = self._light_levels(seen.ravel(), expected, colour, mask, keep)
        as_drawn = np.abs(seen.ravel() - expected)
        in_other_light = np.abs(seen.ravel() - level.repeat(k, axis=0).repeat(k, axis=1).ravel() * expected)
        diff = np.minimum(as_drawn, in_other_light) / gain
        cell_diff = diff.reshape(n, k, n, k).mean(axis=(1, 3))
        covered = cells_inside & (cell_diff > CELL_DIFFERENCE_THRESHOLD)
        # Something that covers the pad covers its white and its black: where black print beside
        # a "shaded" cell is covered, the shade is that thing too (a shadow leaves black print black).
        shaded = cells_inside & (level != 1.0)
        grown = cv2.dilate(covered.astype(np.uint8), SHADE_NEIGHBOURS).astype(bool)
        covered |= shaded & grown
        return PadSurfaceReport(obs.timestamp, int(cells_inside.sum()), int(covered.sum()), contrast, covered)

    def _light_levels(self, seen: np.ndarray, expected: np.ndarray, colour: np.ndarray | None,
                      mask: np.ndarray, keep: np.ndarray) -> np.ndarray:
        """(CELLS, CELLS): each cell's second light level, the median ratio seen / drawn over its
        white samples in other light (1 where there are too few, or where their colour is not the
        pad's white in that light)."""
        n, k = CELLS_PER_SIDE, SAMPLES_PER_CELL
        white = (self._template > 0.75) & mask
        ratio = seen / np.maximum(expected, 1.0)
        other = white & (np.abs(ratio - 1.0) > SHADED_BEYOND) & (ratio >= MIN_SHADE_FACTOR) & (ratio <= 1.0 / MIN_SHADE_FACTOR)
        cells = lambda a: a.reshape(n, k, n, k).transpose(0, 2, 1, 3).reshape(n, n, k * k)  # noqa: E731
        count = cells(other).sum(axis=2)
        ordered = np.sort(np.where(cells(other), cells(ratio), np.inf), axis=2)
        level = np.take_along_axis(ordered, np.maximum(count - 1, 0)[..., None] // 2, axis=2)[..., 0]
        enough = count >= MIN_WHITE_SAMPLES
        if colour is not None:
            bgr = colour.reshape(-1, 3)
            chroma = bgr / np.maximum(bgr.sum(axis=1, keepdims=True), 1.0)
            fitting = np.zeros(len(white), bool)
            fitting[np.flatnonzero(mask)[keep]] = True
            lit = white & fitting
            if lit.sum() >= MIN_WHITE_SAMPLES:
                reference = chroma[lit].mean(axis=0)
                w = cells(other)[..., None]
                per = np.stack([cells(chroma[:, c]) for c in range(3)], axis=-1)
                mean = (per * w).sum(axis=2) / np.maximum(count, 1)[..., None]
                enough &= np.linalg.norm(mean - reference, axis=-1) <= MAX_SHADOW_CHROMA_SHIFT
        return np.where(enough, level, 1.0)

    @staticmethod
    def _fit(template: np.ndarray, seen: np.ndarray) -> tuple[float, float, np.ndarray] | None:
        """seen ~ gain * template + offset, refit once without the worst quarter (the covered
        part), with the samples it was fitted on; None where the visible drawing has too little
        black and white to fit."""
        keep = np.ones(len(template), bool)
        fit = None
        for _ in range(2):
            t = template[keep]
            if len(t) < 20 or (t < 0.25).sum() < 10 or (t > 0.75).sum() < 10:
                break
            (gain, offset), *_ = np.linalg.lstsq(np.column_stack([t, np.ones(len(t))]), seen[keep], rcond=None)
            fit = (max(float(gain), 1e-3), float(offset), keep)
            resid = np.abs(seen - (fit[0] * template + fit[1]))
            keep = resid <= np.quantile(resid, 0.75)
        return fit
