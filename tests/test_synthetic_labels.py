"""The synthetic data's labels follow what the rendering shows (the A-YOLOX paper's §3.1: labels come from
the rendering): a ring hidden under another pad is not asked for."""

import numpy as np

from companion.pads import PatternPadGeometry
from companion.training.synthetic import PadPose, paste_pad, scene_labels

PAD = PatternPadGeometry(1.0)
K = np.array([[229.0, 0, 160], [0, 229.0, 160], [0, 0, 1]])
SIZE = 320


def _labels(poses):
    rng = np.random.default_rng(0)
    img = np.full((SIZE, SIZE, 3), 120, np.uint8)
    for p in poses:
        assert paste_pad(img, p, PAD, rng)
    return scene_labels(poses, PAD, SIZE, None)


def test_a_pad_pasted_over_another_hides_what_it_covers():
    under = PadPose(K, np.eye(3), np.array([0.1, 0.0, 14.0]))  # about 16 px wide
    over = PadPose(K, np.eye(3), np.array([0.0, 0.0, 8.0]))  # nearer, twice as big, on top of it
    labels = _labels([under, over])
    pads = [lab for lab in labels if lab.category == 0]
    assert len(pads) == 1 and not pads[0].ignore  # only the one on top; the one below is hidden
    assert abs(pads[0].box[2] - 2 * PAD.pad_ring_radius_m * 229.0 / 8.0) < 2.0


def test_pads_side_by_side_are_both_labelled():
    left = PadPose(K, np.eye(3), np.array([-3.0, 0.0, 14.0]))
    right = PadPose(K, np.eye(3), np.array([3.0, 0.0, 14.0]))
    pads = [lab for lab in _labels([left, right]) if lab.category == 0]
    assert len(pads) == 2 and not any(p.ignore for p in pads)
