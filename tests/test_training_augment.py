"""The training augmentation keeps every box on its pattern, to the pixel (no torch needed)."""

import numpy as np
import pytest

from companion.training.augment import FILL, affine_window, mirror, turn

S = 40


def _blocks(rng, n=5):
    """A scene of bright rectangles, each labelled with its pixel-centre box: pixels i0..i1
    cover [i0 - 0.5, i1 + 0.5]."""
    img = np.zeros((S, S, 3), np.uint8)
    labs = []
    for k in range(n):
        x0, y0 = rng.integers(0, S - 8, 2)
        w, h = rng.integers(1, 8, 2)
        img[y0:y0 + h, x0:x0 + w] = 40 * (k + 1)
        labs.append((k, x0 - 0.5, y0 - 0.5, x0 + w - 0.5, y0 + h - 0.5, 0))
    return img, np.array(labs, np.float32)


def _box_of(img, value):
    ys, xs = np.nonzero(img[..., 0] == value)
    return np.array([xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5])


def _assert_on_pattern(img, lab):
    for row in lab:
        k = int(row[0])
        np.testing.assert_array_equal(row[1:5], _box_of(img, 40 * (k + 1)))


@pytest.mark.parametrize("turns", [0, 1, 2, 3])
@pytest.mark.parametrize("mirrored", [False, True])
def test_mirror_and_turns_keep_boxes_exact(mirrored, turns):
    rng = np.random.default_rng(turns + 10 * mirrored)
    img, lab = _blocks(rng)
    # later blocks may cover earlier ones: compare against the image as drawn
    lab = np.array([[r[0], *_box_of(img, 40 * (int(r[0]) + 1)), 0] for r in lab], np.float32)
    if mirrored:
        img, lab = mirror(img, lab)
    for _ in range(turns):
        img, lab = turn(img, lab)
    _assert_on_pattern(img, lab)


def test_mirror_and_turn_are_the_pixel_permutations_the_shipped_model_was_trained_with():
    # OpenCV's flip and rotate replaced numpy's slower copies; the training samples must not change
    img = np.random.default_rng(3).integers(0, 256, (416, 416, 3), dtype=np.uint8)
    lab = np.zeros((0, 6), np.float32)
    np.testing.assert_array_equal(mirror(img, lab)[0], img[:, ::-1])
    np.testing.assert_array_equal(turn(img, lab)[0], np.rot90(img))


def test_mirror_moves_a_corner_pixel_to_the_opposite_corner():
    img = np.zeros((S, S, 3), np.uint8)
    img[0, 0] = 255
    lab = np.array([[0, -0.5, -0.5, 0.5, 0.5, 0]], np.float32)
    out, out_lab = mirror(img, lab)
    assert out[0, S - 1, 0] == 255
    np.testing.assert_array_equal(out_lab[0, 1:5], [S - 1.5, -0.5, S - 0.5, 0.5])


@pytest.mark.parametrize("scale, shift", [(1.0, (3.0, -2.0)), (2.0, (-7.5, 4.25)), (0.75, (5.0, 5.0))])
def test_window_moves_boxes_with_the_image(scale, shift):
    """A blob's centroid in the window is where the label transform puts the blob's box centre."""
    ys, xs = np.mgrid[0:S, 0:S]
    blob = np.exp(-((xs - 17) ** 2 + (ys - 12) ** 2) / (2 * 2.0 ** 2))
    img = np.repeat((FILL + 141 * blob).round().astype(np.uint8)[..., None], 3, axis=2)  # on the border's grey
    lab = np.array([[1, 17 - 3, 12 - 3, 17 + 3, 12 + 3, 0]], np.float32)  # centred on the blob
    m = np.array([[scale, 0, shift[0]], [0, scale, shift[1]]])
    out, out_lab = affine_window(img, lab, m, S, ignore_min_px=3, label_min_px=6, label_min_visible=0.6)
    w = out[..., 0].astype(float) - FILL
    centroid = np.array([(w * xs).sum(), (w * ys).sum()]) / w.sum()
    centre = np.array([(out_lab[0, 1] + out_lab[0, 3]) / 2, (out_lab[0, 2] + out_lab[0, 4]) / 2])
    np.testing.assert_allclose(centroid, [17 * scale + shift[0], 12 * scale + shift[1]], atol=0.05)
    np.testing.assert_allclose(centre, centroid, atol=0.05)


def test_window_drops_cut_boxes_and_marks_the_partly_visible_ones():
    lab = np.array([[0, 2, 2, 12, 12, 0],     # inside: kept as a label
                    [0, 30, 30, 50, 50, 0],   # a quarter inside: dropped
                    [1, 30, 2, 44, 12, 0],    # 10 of 14 px wide inside (71 %): kept
                    [1, 32, 14, 44, 24, 0],   # 8 of 12 inside (67 %, under 0.7): an ignore region
                    [1, 5, 30, 7, 32, 0]],    # 2 px across: dropped
                   np.float32)
    img = np.zeros((S, S, 3), np.uint8)
    _, out = affine_window(img, lab, np.array([[1.0, 0, 0], [0, 1.0, 0]]), S, ignore_min_px=3, label_min_px=6,
                           label_min_visible=0.7)
    np.testing.assert_array_equal(out[:, 1:5], [[2, 2, 12, 12], [30, 2, 40, 12], [32, 14, 40, 24]])
    np.testing.assert_array_equal(out[:, 5], [0, 0, 1])
