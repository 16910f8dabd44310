"""Obstacles in the simulated world: where they are (scripted paths), what they look like (solid
prisms: people with real photographs on their sides, drawn cars and boxes) and what a perfect
detector would report.

The fake autopilot's process moves them (it knows the vehicle's true height, which starts
them) and publishes their places with the vehicle's truth; the camera process draws them and,
for the ground-truth detector, projects their footprints into the image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from companion.assets import sample_photo

from .scenario import SimDetector, SimObstacle

MAX_OBSTACLES = 8
FIELDS_PER_OBSTACLE = 4  # active, north, east, heading
TEXTURE_PX_PER_M = 160.0
FALSE_ALARM_LABEL = "person"


class ObstacleWorld:
    """Scripted motion of every obstacle, relative to the pad's true centre."""

    def __init__(self, obstacles: tuple[SimObstacle, ...], pad_ne):
        self.obstacles = obstacles
        self.pad_ne = np.asarray(pad_ne, float)[:2]
        self.started: list[float | None] = [None] * len(obstacles)
        self.legs = [self._legs(o) for o in obstacles]

    @staticmethod
    def _legs(o: SimObstacle) -> list[tuple[float, float, np.ndarray, np.ndarray]]:
        return path_legs([np.array([w.north_m, w.east_m]) for w in o.path], [w.wait_s for w in o.path], o.speed_m_s)

    def step(self, t: float, height_m: float, since_start_s: float) -> None:
        start_when_due(self.obstacles, self.started, t, height_m, since_start_s)

    def state(self, t: float) -> np.ndarray:
        """(MAX_OBSTACLES, 4): active, north, east, heading (rad), in the simulator's NED frame."""
        out = np.zeros((MAX_OBSTACLES, FIELDS_PER_OBSTACLE))
        for i, o in enumerate(self.obstacles):
            pos = path_position(self.legs[i], self.started[i], t, o.leaves)
            if pos is not None:
                out[i] = [1.0, *(self.pad_ne + pos), math.radians(o.heading_deg)]
        return out


def _leg_time(length: float, speed: float, accel: float | None) -> float:
    if accel is None:
        return length / speed
    if length <= speed * speed / accel:  # never reaches cruise speed: accelerate, then brake
        return 2.0 * math.sqrt(length / accel)
    return length / speed + speed / accel


def leg_fraction(tau: float, duration: float, length: float, accel: float | None) -> float:
    """How far along a leg (0..1) a mover is tau seconds into it: constant speed, or (with an
    acceleration limit) speeding up and braking at its ends."""
    if duration <= 0 or length <= 0:
        return 1.0
    tau = min(max(tau, 0.0), duration)
    if accel is None:
        return tau / duration
    # length = accel * t_acc * (duration - t_acc): the time spent speeding up (and braking)
    t_acc = 0.5 * (duration - math.sqrt(max(duration * duration - 4.0 * length / accel, 0.0)))
    v = accel * t_acc
    if tau < t_acc:
        d = 0.5 * accel * tau * tau
    elif tau <= duration - t_acc:
        d = 0.5 * accel * t_acc * t_acc + v * (tau - t_acc)
    else:
        r = duration - tau
        d = length - 0.5 * accel * r * r
    return min(max(d / length, 0.0), 1.0)


def path_legs(points: list[np.ndarray], waits: list[float], speed: float,
              accel: float | None = None) -> list[tuple[float, float, np.ndarray, np.ndarray]]:
    """(start time, end time, from, to) of each wait and straight leg, from the appearance."""
    out, t = [], 0.0
    for i, p in enumerate(points):
        if waits[i] > 0:
            out.append((t, t + waits[i], p, p))
            t += waits[i]
        if i + 1 < len(points):
            dur = _leg_time(float(np.linalg.norm(points[i + 1] - p)), speed, accel)
            out.append((t, t + dur, p, points[i + 1]))
            t += dur
    if not out:
        out.append((0.0, 0.0, points[0], points[0]))
    return out


def path_position(legs, started: float | None, t: float, leaves: bool, accel: float | None = None) -> np.ndarray | None:
    """Where a scripted mover is at t (None: not yet there, or gone)."""
    if started is None:
        return None
    local = t - started
    if leaves and local > legs[-1][1]:
        return None
    for a, b, p, q in legs:
        if local <= b:
            return p + (q - p) * leg_fraction(local - a, b - a, float(np.linalg.norm(q - p)), accel)
    return legs[-1][3]


def start_when_due(movers, started: list, t: float, height_m: float, since_start_s: float) -> None:
    """Start each mover whose appearance condition (vehicle height, elapsed time) now holds."""
    for i, o in enumerate(movers):
        if started[i] is not None:
            continue
        low = o.appears_below_height_m is None or height_m < o.appears_below_height_m
        late = o.appears_after_s is None or since_start_s >= o.appears_after_s
        if low and late:
            started[i] = t


MAX_INTRUDERS = 4
FIELDS_PER_INTRUDER = 5  # active, north, east, down, heading


class IntruderWorld:
    """Scripted flight of the other aircraft, relative to the pad's true centre and the ground."""

    def __init__(self, intruders, pad_ne):
        self.intruders = intruders
        self.pad = np.array([*np.asarray(pad_ne, float)[:2], 0.0])
        self.started: list[float | None] = [None] * len(intruders)
        self.legs = [path_legs([np.array([w.north_m, w.east_m, -w.height_m]) for w in o.path], [w.wait_s for w in o.path],
                               o.speed_m_s, o.accel_m_s2) for o in intruders]

    def step(self, t: float, height_m: float, since_start_s: float) -> None:
        start_when_due(self.intruders, self.started, t, height_m, since_start_s)

    def state(self, t: float) -> np.ndarray:
        """(MAX_INTRUDERS, 5): active, north, east, down, heading (rad), simulator NED."""
        out = np.zeros((MAX_INTRUDERS, FIELDS_PER_INTRUDER))
        for i, o in enumerate(self.intruders):
            pos = path_position(self.legs[i], self.started[i], t, o.leaves, o.accel_m_s2)
            if pos is not None:
                out[i] = [1.0, *(self.pad + pos), math.radians(o.heading_deg)]
        return out


def footprint_corners(centre_ne, heading: float, size: tuple[float, float]) -> np.ndarray:
    """(4, 2) ground corners (north, east) of an obstacle: length along its heading, width across."""
    c, s = math.cos(heading), math.sin(heading)
    along, across = np.array([c, s]) * size[0] / 2, np.array([-s, c]) * size[1] / 2
    centre = np.asarray(centre_ne, float)
    return np.array([centre + along - across, centre + along + across, centre - along + across, centre - along - across])


# ----------------------------------------------------------------------------- looks

# A person's body: chest to back, shoulder to shoulder (the footprint around it stays o.size).
PERSON_BODY_M = (0.3, 0.5)
PERSON_PHOTO_COLUMNS = {"camera": (0.0, 0.64), "astronaut": (0.18, 0.84)}  # where the person is (fraction of width)
PERSON_TORSO_FRACTION = 0.58  # of the height: head to hips is the photograph, below it the legs
PERSON_HEAD_M = (0.21, 0.17)  # seen from above: front to back, across
LYING_PERSON_THICKNESS_M = 0.25
HAIR_BGR = (35, 42, 55)
CAR_COLOURS_BGR = [(40, 40, 160), (170, 170, 175), (30, 30, 30), (150, 90, 30)]
CAR_GLASS_BGR = (35, 30, 25)
CAR_BODY_HEIGHT_FRACTION = 0.62  # the body below the windows; the cabin above it
CAR_CABIN_LENGTH_FRACTION = 0.52
CAR_CABIN_WIDTH_FRACTION = 0.88
CAR_CABIN_OFFSET_FRACTION = -0.06  # its centre behind the car's (of the length)
CAR_WHEEL_RADIUS_M = 0.32
BOX_TAPE_DOWN_FRACTION = 0.35  # packing tape runs over the edge, this far down the front and back


def _photo(name: str) -> np.ndarray:
    return sample_photo(name)  # one of scikit-image's sample photographs, BGR


def _car_colour(rng: np.random.Generator) -> list[int]:
    return [int(v) for v in rng.choice(CAR_COLOURS_BGR)]


def _car(length_px: int, width_px: int, colour) -> np.ndarray:
    img = np.full((length_px, width_px, 3), 90, np.uint8)
    cv2.rectangle(img, (2, 2), (width_px - 3, length_px - 3), colour, -1)
    glass = CAR_GLASS_BGR
    cv2.rectangle(img, (int(0.12 * width_px), int(0.22 * length_px)), (int(0.88 * width_px), int(0.34 * length_px)), glass, -1)
    cv2.rectangle(img, (int(0.14 * width_px), int(0.70 * length_px)), (int(0.86 * width_px), int(0.78 * length_px)), glass, -1)
    return img


def _cardboard(shape_px: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    img = np.zeros((shape_px[0], shape_px[1], 3), np.float32)
    img[:] = (70, 130, 175)  # cardboard (BGR)
    img += rng.normal(0, 6, img.shape)
    return img


def _box(side_px: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    img = _cardboard(side_px, rng)
    w = max(side_px[1] // 8, 2)
    c = side_px[1] // 2
    img[:, c - w // 2:c + w // 2] = (150, 170, 180)  # packing tape
    return np.clip(img, 0, 255).astype(np.uint8)


def obstacle_texture(o: SimObstacle, rng: np.random.Generator) -> np.ndarray:
    """The obstacle's footprint seen from above, as it was drawn flat on the ground; rows run
    along its heading (row 0 at the front)."""
    length, width = o.size
    lp, wp = max(int(length * TEXTURE_PX_PER_M), 8), max(int(width * TEXTURE_PX_PER_M), 8)
    if o.kind == "person":
        return cv2.resize(_photo(o.photo), (wp, lp), interpolation=cv2.INTER_AREA)
    if o.kind == "car":
        return _car(lp, wp, _car_colour(rng))
    return _box((lp, wp), rng)


@dataclass(frozen=True)
class Block:
    """One upright prism of an obstacle, in the obstacle's frame (along its heading, across to its
    right, up). Faces (each seen from outside: row 0 at the top, column 0 at the viewer's left):
    top (row 0 at the front, column 0 at the left, as obstacle_texture), front (facing along the
    heading), back, left, right. A block with no height has a top only (a picture on the ground)."""

    along_m: float  # centre, from the obstacle's centre
    across_m: float
    length_m: float
    width_m: float
    bottom_m: float  # above the ground
    top_m: float
    faces: dict


def _px(m: float) -> int:
    return max(int(round(m * TEXTURE_PX_PER_M)), 4)


def _u8(img) -> np.ndarray:
    return np.clip(img, 0, 255).astype(np.uint8)


def _person_blocks(o: SimObstacle, rng: np.random.Generator) -> list[Block]:
    if o.posture == "flat":
        length, width = o.size
        return [Block(0.0, 0.0, length, width, 0.0, 0.0, {"top": obstacle_texture(o, rng)})]
    depth, across = PERSON_BODY_M
    height = o.height
    photo = _photo(o.photo)
    a, b = PERSON_PHOTO_COLUMNS.get(o.photo, (0.0, 1.0))
    person = photo[:, int(a * photo.shape[1]):int(b * photo.shape[1])]
    torso_rows = _px(PERSON_TORSO_FRACTION * height)
    legs_rows = max(_px(height) - torso_rows, 2)
    # Trousers the colour of the photograph's bottom rows (the suit, the coat), two legs.
    trousers = person[-person.shape[0] // 10:].reshape(-1, 3).mean(axis=0) * 0.8

    def side(strip: np.ndarray, width_m: float) -> np.ndarray:
        cols = _px(width_m)
        upper = cv2.resize(strip, (cols, torso_rows), interpolation=cv2.INTER_AREA)
        legs = np.empty((legs_rows, cols, 3), np.float32)
        legs[:] = trousers
        legs += rng.normal(0, 5, legs.shape)
        c, gap = cols // 2, max(cols // 12, 1)
        legs[:, c - gap:c + gap] *= 0.55  # between the legs
        legs[-max(legs_rows // 20, 1):] = 25  # shoes
        return np.vstack([upper, _u8(legs)])

    front = side(person, across)
    if o.posture == "lying":
        # Seen from above, the front of the person (head at the front); the rest plain clothing.
        thick = LYING_PERSON_THICKNESS_M

        def plain(w_m, colour) -> np.ndarray:
            img = np.empty((_px(thick), _px(w_m), 3), np.float32)
            img[:] = colour
            img += rng.normal(0, 5, img.shape)
            return _u8(img)

        clothing = person[int(0.55 * person.shape[0]):int(0.8 * person.shape[0])].reshape(-1, 3).mean(axis=0)
        faces = {"top": front, "front": plain(across, HAIR_BGR), "back": plain(across, (25, 25, 25)),
                 "left": plain(height, clothing * 0.8), "right": plain(height, clothing * 0.8)}
        return [Block(0.0, 0.0, height, across, 0.0, thick, faces)]
    centre = person[:, int(0.4 * person.shape[1]):int(0.6 * person.shape[1])]
    profile = side(centre, depth)
    # From above: shoulders the colour of the clothing, and the head.
    rows, cols = _px(depth), _px(across)
    torso = person[int(0.55 * person.shape[0]):int(0.8 * person.shape[0])]
    top = np.empty((rows, cols, 3), np.float32)
    top[:] = torso.reshape(-1, 3).mean(axis=0)
    top += rng.normal(0, 8, top.shape)
    top = _u8(top)
    head = (int(PERSON_HEAD_M[1] * TEXTURE_PX_PER_M / 2), int(PERSON_HEAD_M[0] * TEXTURE_PX_PER_M / 2))
    cv2.ellipse(top, (cols // 2, rows // 2), head, 0, 0, 360, HAIR_BGR, -1, cv2.LINE_AA)
    faces = {"top": top, "front": front, "back": _u8(front[:, ::-1] * 0.85), "left": profile, "right": profile[:, ::-1].copy()}
    return [Block(0.0, 0.0, depth, across, 0.0, height, faces)]


def _car_blocks(o: SimObstacle, rng: np.random.Generator) -> list[Block]:
    length, width = o.size
    height = o.height
    colour = _car_colour(rng)
    paint = np.array(colour, np.float32)
    body_h = CAR_BODY_HEIGHT_FRACTION * height
    cab_l, cab_w = CAR_CABIN_LENGTH_FRACTION * length, CAR_CABIN_WIDTH_FRACTION * width

    def panel(w_m, h_m, base) -> np.ndarray:
        img = np.empty((_px(h_m), _px(w_m), 3), np.float32)
        img[:] = base
        img += rng.normal(0, 3, img.shape)
        return img

    # Body sides: paint, a door line, a dark sill, two wheels.
    side = panel(length, body_h, paint)
    rows, cols = side.shape[:2]
    k = TEXTURE_PX_PER_M
    cv2.line(side, (cols // 2, int(0.1 * rows)), (cols // 2, int(0.8 * rows)), (paint * 0.6).tolist(), 1)
    side[int(0.85 * rows):] *= 0.5
    for x in (-0.32, 0.32):
        centre = (int(cols / 2 + x * length * k), rows - 1 - int(0.6 * CAR_WHEEL_RADIUS_M * k))
        cv2.circle(side, centre, int(CAR_WHEEL_RADIUS_M * k), (20, 20, 20), -1, cv2.LINE_AA)
        cv2.circle(side, centre, int(0.45 * CAR_WHEEL_RADIUS_M * k), (120, 120, 125), -1, cv2.LINE_AA)
    # Front: grille and headlights; back: tail lights.
    front = panel(width, body_h, paint)
    rows, cols = front.shape[:2]
    cv2.rectangle(front, (int(0.3 * cols), int(0.35 * rows)), (int(0.7 * cols), int(0.6 * rows)), (25, 25, 25), -1)
    back = panel(width, body_h, paint)
    for x in (0.08, 0.74):
        cv2.rectangle(front, (int(x * cols), int(0.2 * rows)), (int((x + 0.18) * cols), int(0.38 * rows)), (215, 230, 235), -1)
        cv2.rectangle(back, (int(x * cols), int(0.2 * rows)), (int((x + 0.18) * cols), int(0.38 * rows)), (30, 30, 170), -1)
    body = Block(0.0, 0.0, length, width, 0.0, body_h,
                 {"top": _car(_px(length), _px(width), colour), "front": _u8(front), "back": _u8(back),
                  "left": _u8(side), "right": _u8(side[:, ::-1])})
    # Cabin: glass all round between pillars of paint, a roof.
    cab_h = height - body_h

    def glass(w_m, pillars) -> np.ndarray:
        img = panel(w_m, cab_h, np.array(CAR_GLASS_BGR, np.float32))
        rows, cols = img.shape[:2]
        img[:max(rows // 8, 1)] = paint  # the roof's edge
        for x in pillars:
            c, half = int(x * (cols - 1)), max(cols // 30, 2)
            img[:, max(c - half, 0):c + half + 1] = paint
        return _u8(img)

    roof = panel(cab_w, cab_l, paint * 0.92)  # rows along the heading
    cabin = Block(CAR_CABIN_OFFSET_FRACTION * length, 0.0, cab_l, cab_w, body_h, height,
                  {"top": _u8(roof), "front": glass(cab_w, (0.0, 1.0)), "back": glass(cab_w, (0.0, 1.0)),
                   "left": glass(cab_l, (0.0, 0.5, 1.0)), "right": glass(cab_l, (0.0, 0.5, 1.0))})
    return [body, cabin]


def _box_blocks(o: SimObstacle, rng: np.random.Generator) -> list[Block]:
    length, width = o.size
    height = o.height
    top = _box((_px(length), _px(width)), rng)
    tape_w = max(top.shape[1] // 8, 2)

    def side(w_m, taped: bool) -> np.ndarray:
        img = _cardboard((_px(height), _px(w_m)), rng)
        if taped:  # the tape over the top runs down the front and the back
            c = img.shape[1] // 2
            img[:int(BOX_TAPE_DOWN_FRACTION * img.shape[0]), c - tape_w // 2:c + tape_w // 2] = (150, 170, 180)
        return _u8(img)

    faces = {"top": top, "front": side(width, True), "back": side(width, True), "left": side(length, False),
             "right": side(length, False)}
    return [Block(0.0, 0.0, length, width, 0.0, height, faces)]


def obstacle_blocks(o: SimObstacle, rng: np.random.Generator) -> list[Block]:
    """The obstacle as upright textured prisms, drawn in this order (lower ones first)."""
    if o.kind == "person":
        return _person_blocks(o, rng)
    if o.kind == "car":
        return _car_blocks(o, rng)
    return _box_blocks(o, rng)


# ----------------------------------------------------------------------------- detector


class GroundTruthDetections:
    """What a detector that knows the truth reports for one frame, with the scenario's flaws."""

    def __init__(self, obstacles: tuple[SimObstacle, ...], cfg: SimDetector, width: int, height: int, seed: int):
        self.obstacles = obstacles
        self.cfg = cfg
        self.size = (width, height)
        self.rng = np.random.default_rng(seed + 7)
        self.labels = sorted({o.detector_label for o in obstacles if o.detector_label} | {FALSE_ALARM_LABEL})

    def frame(self, states: np.ndarray, project, distort) -> list[tuple[float, float, float, float, float, int]]:
        """project: (N, 3) NED points -> (N, 2) ideal pinhole pixels of this frame (NaN behind the
        camera); distort: ideal -> distorted pixels, valid inside the image. The footprint is
        clipped to the image in the ideal view first: a lens model evaluated far outside its
        field of view folds points back into the image. Returns (x1, y1, x2, y2, score, label)."""
        w, h = self.size
        view = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32)
        out = []
        for o, st in zip(self.obstacles, states):
            if st[0] < 0.5 or o.detector_label is None:
                continue
            corners = footprint_corners(st[1:3], st[3], o.size)
            px = project(np.column_stack([corners, np.zeros(4)]))
            if not np.all(np.isfinite(px)):
                continue
            hull = cv2.convexHull(px.astype(np.float32))
            full = cv2.contourArea(hull)
            seen, clipped = cv2.intersectConvexConvex(hull, view)
            if clipped is None or full <= 0 or seen < self.cfg.min_visible_fraction * full:
                continue
            if self.rng.random() < self.cfg.miss_probability:
                continue
            poly = clipped.reshape(-1, 2).astype(float)
            edges = np.concatenate([np.linspace(a, b, 8, endpoint=False) for a, b in zip(poly, np.roll(poly, -1, axis=0))])
            dpx = distort(edges)  # straight edges curve through the lens
            x1, y1 = np.clip(dpx.min(axis=0), 0, [w - 1, h - 1])
            x2, y2 = np.clip(dpx.max(axis=0), 0, [w - 1, h - 1])
            noise = self.rng.normal(0.0, self.cfg.box_noise_px, 4) if self.cfg.box_noise_px > 0 else np.zeros(4)
            b = np.array([x1, y1, x2, y2]) + noise
            out.append((*map(float, b), 0.9, self.labels.index(o.detector_label)))
        for _ in range(self.rng.poisson(self.cfg.false_alarms_per_frame)):
            bw, bh = self.rng.uniform(20, 120, 2)
            x, y = self.rng.uniform(0, w - bw), self.rng.uniform(0, h - bh)
            out.append((x, y, x + bw, y + bh, 0.5, self.labels.index(FALSE_ALARM_LABEL)))
        return out
