import math

import numpy as np
import pytest

from companion.geometry import polygons_overlap
from companion.safety.overlap import boxes_overlap, pad_polygon_ne, paper_overlap

PAD = (0.0, 0.0, 10.0, 10.0)


@pytest.mark.parametrize(
    "obstacle, expected",
    [
        ((2, 2, 4, 4), True),  # inside the pad
        ((8, 8, 12, 12), True),  # over a corner
        ((-2, -2, 12, 12), True),  # covering the whole pad
        ((11, 0, 14, 10), False),  # beside it
        ((0, 11, 10, 14), False),  # below it
        ((-5, 4, 15, 6), True),  # the cross: wider than the pad, narrower in y
        ((4, -5, 6, 15), True),  # the cross the other way
    ],
)
def test_exact_overlap_covers_the_paper_cases_and_the_cross(obstacle, expected):
    assert boxes_overlap(PAD, obstacle) is expected


def test_the_paper_algorithm_misses_the_cross_case():
    assert paper_overlap(PAD, (2, 2, 4, 4)) and paper_overlap(PAD, (8, 8, 12, 12))
    assert paper_overlap(PAD, (-5, 4, 15, 6)) is False  # the miss the exact test fixes
    assert boxes_overlap(PAD, (-5, 4, 15, 6)) is True


def test_margin_grows_the_pad():
    assert not boxes_overlap(PAD, (11, 0, 14, 10))
    assert boxes_overlap(PAD, (11, 0, 14, 10), margin=1.5)


def test_ground_plane_polygons_with_heading_and_margin():
    pad = pad_polygon_ne((0.0, 0.0), math.radians(45), 1.2, margin_m=0.0)
    # A box 1 m east of the centre: clear of the rotated pad (half-diagonal 0.85 m) ...
    car = np.array([[-0.5, 1.0], [0.5, 1.0], [0.5, 3.0], [-0.5, 3.0]])
    assert not polygons_overlap(pad, car)
    # ... but inside a 0.5 m safety margin.
    assert polygons_overlap(pad_polygon_ne((0.0, 0.0), math.radians(45), 1.2, margin_m=0.5), car)
