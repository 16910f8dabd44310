"""The decoder of each ONNX export format, on tiny generated models whose output is a known
tensor: one box of a known class must come back where it was put, in the original image."""

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from companion.errors import ModelFileError
from companion.perception.onnx_models import (
    NanoDetDecoder,
    OnnxDetector,
    UltralyticsDecoder,
    Yolov5Decoder,
    YoloxDecoder,
)

LABELS = ["person", "car", "dog"]
SIZE = 64
IMAGE = np.zeros((48, 64, 3), np.uint8)  # letterboxed into 64 x 64 with 8 px bands above and below


def constant_model(path, output: np.ndarray, out_name="output0"):
    """input [1, 3, SIZE, SIZE] -> output (a constant, plus 0 x the input's mean)."""
    inp = helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, SIZE, SIZE])
    out = helper.make_tensor_value_info(out_name, TensorProto.FLOAT, list(output.shape))
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),  # a scalar
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Add", ["z", "const"], [out_name]),
    ]
    inits = [numpy_helper.from_array(np.array(0.0, np.float32), "zero"),
             numpy_helper.from_array(output.astype(np.float32), "const")]
    graph = helper.make_graph(nodes, "tiny", [inp], [out], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


# A box at (cx, cy, w, h) = (32, 30, 16, 12) input px: in the 64 x 48 image, (24, 16)-(40, 28).
EXPECTED = (24.0, 16.0, 40.0, 28.0)


def test_ultralytics_yolov8_layout(tmp_path):
    n = 10
    out = np.zeros((1, 4 + len(LABELS), n))
    out[0, :4, 3] = [32, 30, 16, 12]
    out[0, 4 + 1, 3] = 0.9  # car
    det = OnnxDetector(constant_model(tmp_path / "v8.onnx", out), LABELS, "yolov8")
    (d,) = det.detect(IMAGE)
    assert d.label == "car" and d.score == pytest.approx(0.9) and d.box == pytest.approx(EXPECTED, abs=1e-3)


def test_yolov5_layout_multiplies_objectness(tmp_path):
    out = np.zeros((1, 7, 5 + len(LABELS)))
    out[0, 2, :5] = [32, 30, 16, 12, 0.8]
    out[0, 2, 5 + 2] = 0.75  # dog
    out[0, 5, :5] = [10, 10, 4, 4, 0.2]  # objectness too low
    out[0, 5, 5] = 0.9
    det = OnnxDetector(constant_model(tmp_path / "v5.onnx", out), LABELS, "yolov5")
    (d,) = det.detect(IMAGE)
    assert d.label == "dog" and d.score == pytest.approx(0.6) and d.box == pytest.approx(EXPECTED, abs=1e-3)


def test_yolox_raw_grid_outputs(tmp_path):
    n = sum((SIZE // s) ** 2 for s in (8, 16, 32))
    out = np.zeros((1, n, 5 + len(LABELS)))
    # stride 8 grid is 8 x 8; cell (col 3, row 3) -> centre (3 + 1, 3 + 0.75) * 8 = (32, 30)
    i = 3 * 8 + 3
    out[0, i, :5] = [1.0, 0.75, np.log(2.0), np.log(1.5), 0.9]
    out[0, i, 5] = 1.0  # person
    det = OnnxDetector(constant_model(tmp_path / "yolox.onnx", out), LABELS, "yolox")
    (d,) = det.detect(IMAGE)
    assert d.label == "person" and d.score == pytest.approx(0.9) and d.box == pytest.approx(EXPECTED, abs=1e-3)


def test_a_model_of_the_wrong_layout_is_named_with_both_shapes(tmp_path):
    out = np.zeros((1, 10, 5 + len(LABELS)))  # a YOLOv5 layout
    path = constant_model(tmp_path / "v5.onnx", out)
    with pytest.raises(ModelFileError) as exc:
        OnnxDetector(path, LABELS, "yolov8")
    msg = str(exc.value)
    assert "v5.onnx" in msg and "expected" in msg and "(1, 10, 8)" in msg
    with pytest.raises(ModelFileError, match="unknown format"):
        OnnxDetector(path, LABELS, "detr")


@pytest.mark.parametrize("decoder, rgb, mean, std", [
    (YoloxDecoder(32, 2), False, 0.0, 1.0),
    (UltralyticsDecoder(32, 2), True, 0.0, 255.0),
    (Yolov5Decoder(32, 2), True, 0.0, 255.0),
    (NanoDetDecoder(32, 2), False, NanoDetDecoder.MEAN_BGR, NanoDetDecoder.STD_BGR),
])
def test_each_format_gets_its_pixels_as_one_contiguous_nchw_float_tensor(decoder, rgb, mean, std):
    img = np.random.default_rng(0).integers(0, 256, (32, 32, 3), dtype=np.uint8)
    img[0, 0] = (10, 20, 30)  # B, G, R
    x = decoder.preprocess(img)
    expected = ((img[..., ::-1] if rgb else img).astype(np.float32) - mean) / std
    assert x.shape == (1, 3, 32, 32) and x.dtype == np.float32 and x.flags["C_CONTIGUOUS"]
    np.testing.assert_allclose(x[0].transpose(1, 2, 0), expected, rtol=1e-6)
    first = 30.0 if rgb else 10.0
    assert x[0, 0, 0, 0] == pytest.approx((first - np.ravel(mean)[0]) / np.ravel(std)[0])
