"""INT8 quantization of a trained detector for the edge (the Ghost-YOLOv11n paper's deployment step, on onnxruntime).

Static quantization in QDQ format, weights per channel (int8), activations per tensor (uint8),
calibrated over the first `calibration_images` training scenes in file order (a fixed order:
the same command gives the same model) with the 99.999th percentile of each activation's histogram
(onnxruntime's Percentile method: MinMax let a few bright sky pixels set the scales, and the
faint, small, far drones lost their scores). The last layers stay in float: the three
1x1 prediction convolutions per level and what follows them (sigmoid, concatenation), because
the one output tensor mixes raw box offsets with 0..1 scores and a single 8-bit scale for both
would cost the scores their resolution. The result reads like the float model: input BGR
0..255 of free size, output [1, N, 5 + C] for the product's YOLOX decoder. No torch needed.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import onnx

from .experiment import Experiment, write_training_set

PERCENTILE = 99.999
# Weights in 7 bits: on x86 CPUs without VNNI (AVX2, AVX-512 before VNNI) onnxruntime multiplies
# uint8 by int8 with VPMADDUBSW, whose 16-bit sums saturate on full-range weights. With 8-bit
# weights the models held their accuracy on an Intel Xeon (VNNI) but not on an AMD EPYC Zen 3
# (AVX2): drone-silu-int8 mAP50 65.7 % there, 36.5 % here. So: reduce_range in quantize().
QUANTIZED_PREFIXES = ("/backbone/", "/neck/", "/head/stems", "/head/cls_convs", "/head/reg_convs")


class SceneReader:
    """onnxruntime's CalibrationDataReader over the first n training scenes, in file order."""

    def __init__(self, data_dir: Path, n: int, input_name: str = "images"):
        coco = json.loads((Path(data_dir) / "annotations.json").read_text())
        names = sorted(im["file_name"] for im in coco["images"])[:n]
        self.paths = [Path(data_dir) / "images" / name for name in names]
        self.input_name = input_name
        self._it = iter(self.paths)

    def get_next(self):
        path = next(self._it, None)
        if path is None:
            return None
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise FileNotFoundError(f"{path}: calibration image missing or unreadable")
        return {self.input_name: img.astype(np.float32).transpose(2, 0, 1)[None].copy()}

    def rewind(self) -> None:
        self._it = iter(self.paths)


def float_nodes(model_path: Path) -> list[str]:
    """The nodes left in float: the computing nodes outside the backbone, neck and head branches."""
    graph = onnx.load(str(model_path)).graph
    return [n.name for n in graph.node if not n.name.startswith(QUANTIZED_PREFIXES) and n.op_type not in ("Constant", "Identity")]


def quantize(exp: Experiment, command: str) -> dict:
    """exp.output -> exp.quantized (INT8 QDQ), with a .json record and a .md provenance."""
    from onnxruntime import __version__ as ort_version
    from onnxruntime.quantization import (
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )

    if exp.quantized is None:
        raise ValueError(f"experiment {exp.name} has no INT8 model")
    src, dst = Path(exp.output), Path(exp.quantized)
    if not src.is_file():
        raise FileNotFoundError(f"{src}: train the float model first (companion train --exp {exp.name})")
    if not (exp.data_dir / "annotations.json").is_file():
        write_training_set(exp)
    from onnxruntime.quantization.shape_inference import quant_pre_process

    started = time.perf_counter()
    reader = SceneReader(exp.data_dir, exp.calibration_images)
    with tempfile.TemporaryDirectory() as tmp:
        # onnxruntime's recommended pre-processing: shape inference and graph clean-up (the
        # exporter's Identity nodes on shared initializers hide biases from the quantizer).
        prepared = Path(tmp) / "prepared.onnx"
        quant_pre_process(str(src), str(prepared), skip_symbolic_shape=True)
        excluded = float_nodes(prepared)
        quantize_static(str(prepared), str(dst), reader, quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        calibrate_method=CalibrationMethod.Percentile, nodes_to_exclude=excluded,
                        reduce_range=True, extra_options={"CalibPercentile": PERCENTILE})
    seconds = time.perf_counter() - started
    float_record = src.with_suffix(".json")
    info = json.loads(float_record.read_text()) if float_record.is_file() else {}
    record = {"float_model": src.name, "float_sha256": hashlib.sha256(src.read_bytes()).hexdigest(),
              "parameters": info.get("parameters"), "gflops": info.get("gflops"), "gflops_input": info.get("gflops_input"),
              "format": "QDQ", "weights": "int8 per channel, 7-bit range",
              "activations": "uint8 per tensor",
              "calibration": f"Percentile {PERCENTILE} over the first {exp.calibration_images} training scenes of {exp.data_dir.name} (file order)",
              "float_nodes": excluded, "seconds": round(seconds, 1), "onnxruntime": ort_version, "command": command}
    dst.with_suffix(".json").write_text(json.dumps(record, indent=1))
    sha = hashlib.sha256(dst.read_bytes()).hexdigest()
    weights_kb = sum(t.raw_data.__len__() for t in onnx.load(str(dst)).graph.initializer if t.data_type == onnx.TensorProto.INT8) / 1024
    lines = [
        f"# Provenance: {dst.name}",
        "",
        (f"Made by this project, `{command}` (onnxruntime {ort_version} static quantization,"
         f" {time.strftime('%Y-%m-%d %H:%M')}), from `{src.name}` (sha256 `{record['float_sha256']}`, see"
         f" `{src.with_suffix('.md').name}`). Do not edit by hand; rerun the command."),
        "",
        (f"- ONNX sha256 `{sha}`; {dst.stat().st_size / 1024:.0f} kB (float: {src.stat().st_size / 1024:.0f} kB): the"
         f" int8 weights are {weights_kb:.0f} kB, the rest is the graph's Quantize/DequantizeLinear nodes and scales."),
        ("- QDQ format, weights int8 per output channel (7-bit range: no saturation on CPUs without VNNI),"
         " activations uint8 per tensor, calibration (percentile"
         f" {PERCENTILE} of the histograms) over the first {exp.calibration_images} training scenes (`data/{exp.data_dir.name}`, file order)."),
        (f"- Left in float: the head's 1x1 prediction convolutions and what follows them ({len(excluded)} nodes), so"
         " that the scores keep their resolution; input BGR 0..255 and output [1, N, 5 + C] as the float model."),
        "- Accuracy and latency beside the float model: `companion eval --task drone`.",
        "- Licence: the project's (MIT); derived from the project's own float model only.",
        "",
    ]
    dst.with_suffix(".md").write_text("\n".join(lines))
    return record
