"""What a training run leaves beside its model: the ONNX export, its GFLOPs, the provenance record;
and the weights read back from an export. Needs torch."""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..errors import ModelFileError
from .checkpoint import NAMING_FIELDS, RESUMABLE_CHANGES, ResumeError, recipe_changes
from .experiment import Experiment
from .network import PatternDetector, conv_bn_pairs, fold_batchnorm


def export_onnx(model: PatternDetector, exp: Experiment) -> Path:
    """ONNX with a free input size (square, a multiple of 32): the detector runs it at its tracking
    input around a found pad and at its acquisition input over whole frames."""
    model = model.eval().to(memory_format=torch.contiguous_format)
    model.export_mode = True
    exp.output.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(1, 3, exp.input_size, exp.input_size)
    torch.onnx.export(model, dummy, str(exp.output), input_names=["images"], output_names=["output"], opset_version=17,
                      dynamo=False, dynamic_axes={"images": {2: "height", 3: "width"}, "output": {1: "anchors"}})
    model.export_mode = False
    return exp.output


def gflops(model: nn.Module, size: int) -> float:
    """Forward GFLOPs at a size x size input (multiply-adds count as two)."""
    from torch.utils.flop_counter import FlopCounterMode

    model.eval()
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(torch.zeros(1, 3, size, size))
    return counter.get_total_flops() / 1e9


def weights_from_onnx(model: PatternDetector, path: Path) -> PatternDetector:
    """Load the weights of an ONNX export of `model`'s architecture into it, BatchNorm folded
    (the export folds it; see fold_batchnorm). The exporter writes the convolutions in the order
    the forward pass runs them, so they are matched in that order, and the result is checked
    against onnxruntime on one input: a file of another architecture is refused, naming it."""
    import onnx
    import onnxruntime as ort
    from onnx import numpy_helper

    try:
        graph = onnx.load(str(path)).graph
    except Exception as exc:
        raise ModelFileError(f"{path}: not a readable ONNX model ({exc})") from exc
    tensors = {t.name: numpy_helper.to_array(t) for t in graph.initializer}
    tensors.update({n.output[0]: numpy_helper.to_array(a.t) for n in graph.node if n.op_type == "Constant"
                    for a in n.attribute if a.name == "value"})
    nodes = [n for n in graph.node if n.op_type == "Conv"]
    ran: list[nn.Conv2d] = []
    hooks = [m.register_forward_hook(lambda m, *_: ran.append(m)) for m in model.modules() if isinstance(m, nn.Conv2d)]
    probe = torch.rand(1, 3, 128, 128, generator=torch.Generator().manual_seed(0)) * 255
    with torch.no_grad():
        model.eval()(probe)
    for h in hooks:
        h.remove()
    if len(ran) != len(nodes):
        raise ModelFileError(f"{path}: {len(nodes)} convolutions, the network has {len(ran)}: another architecture")
    fold_batchnorm(model)  # BatchNorm the identity: the export's kernels and biases replace the folded ones
    bn_after = {id(conv): bn for conv, bn in conv_bn_pairs(model)}
    with torch.no_grad():
        for i, (conv, node) in enumerate(zip(ran, nodes)):
            weight = tensors.get(node.input[1])
            bias = tensors.get(node.input[2]) if len(node.input) > 2 else None
            if weight is None or tuple(weight.shape) != tuple(conv.weight.shape):
                raise ModelFileError(f"{path}: convolution {i} ({node.name}) has kernel "
                                     f"{None if weight is None else tuple(weight.shape)}, the network {tuple(conv.weight.shape)}")
            conv.weight.copy_(torch.from_numpy(weight.copy()))
            target = bn_after[id(conv)].bias if id(conv) in bn_after else conv.bias
            if bias is not None:
                target.copy_(torch.from_numpy(bias.copy()))
    model.export_mode = True
    with torch.no_grad():
        ours = model(probe).numpy()
    model.export_mode = False
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    theirs = session.run(None, {session.get_inputs()[0].name: probe.numpy()})[0]
    if ours.shape != theirs.shape or not np.allclose(ours, theirs, atol=1e-3, rtol=1e-3):
        raise ModelFileError(f"{path}: its weights do not reproduce its outputs in this network "
                             f"(largest difference {np.abs(ours - theirs).max() if ours.shape == theirs.shape else 'shape'}):"
                             " another architecture")
    return model


def export_record(parent: Experiment) -> dict | None:
    """The parent's exported model's record, when its ONNX and JSON exist and the JSON names the
    parent's recipe (a stage may have been exported under another name or path)."""
    record_path = parent.output.with_suffix(".json")
    if not (parent.output.is_file() and record_path.is_file()):
        return None
    try:
        record = json.loads(record_path.read_text())
    except (OSError, ValueError) as exc:
        raise ModelFileError(f"{record_path}: not a readable model record ({exc})") from exc
    changed = recipe_changes(record.get("experiment", {}), parent, ignore=NAMING_FIELDS + RESUMABLE_CHANGES + ("data_dir",))
    if changed:
        raise ResumeError(f"{record_path}: not an export of the {parent.name} recipe ({'; '.join(changed)}); "
                          "delete it to train that stage again")
    return record


DATA_SOURCES = {
    "pattern": "scikit-image's sample photographs and procedural ground as backgrounds",
    "drone": "procedural sky, clouds, sun glare and building and tree silhouettes (companion/training/sky.py), "
             "multirotors projected through the ground camera's pinhole model",
}


REAL_DATA_SOURCE = ("real drones filmed from the ground: F. Svanstrom's Drone-detection-dataset (Halmstad University,"
                    " 2020) as exported by Roboflow (vfedorova/dataset-DroneDetection), CC BY 4.0")


def _relative(path: Path) -> str:
    from .experiment import REPO

    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def cpu_name() -> str:
    """The CPU's model name (what the training times were measured on)."""
    import platform

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def write_provenance(exp: Experiment, summary: dict) -> Path:
    """A human-readable record next to the model: how to rebuild it, from what, and what it cost."""
    import platform

    sha = hashlib.sha256(exp.output.read_bytes()).hexdigest()
    last = summary["history"][-1] if summary["history"] else {}
    exported = time.strftime("%Y-%m-%d %H:%M", time.localtime(exp.output.stat().st_mtime))
    lines = [
        f"# Provenance: {exp.output.name}",
        "",
        f"Trained by this project, `companion train --exp {exp.name}` (torch {summary['torch']}, CPU,"
        f" {exp.threads} threads, {summary.get('cpu', platform.machine())}; exported {exported}). Do not edit by hand;"
        " rerun the command.",
        "",
        f"- ONNX sha256 `{sha}`; {summary['parameters']} parameters, {summary['gflops']} GFLOPs at {exp.flops_size} px.",
        f"- Data: {exp.train_images} synthetic scenes rendered by `companion make-dataset"
        f"{' --task drone' if exp.task != 'pattern' else ''} --split train --seed {exp.train_seed} --images"
        f" {exp.train_images} --out {_relative(exp.data_dir)}` (the training command renders them when missing;"
        f" {DATA_SOURCES[exp.task]}; labels from the rendering). Nothing downloaded.",
        *([f"- Real frames: the training groups of `{_relative(exp.real_data)}` ({REAL_DATA_SOURCE}), split by"
           f" `companion/training/drone_real.py` (its validation groups never trained on), {exp.real_repeat}x per epoch"
           f" at their own 640x480 scale."] if exp.real_data else []),
        f"- Recipe: {exp.epochs} epochs, batch {exp.batch_size}, AdamW lr {exp.learning_rate} (cosine, warm-up"
        f" {exp.warmup_epochs} epoch), EMA {exp.ema_decay}, mosaic p {exp.mosaic_probability} (off for the last"
        f" {exp.no_mosaic_last_epochs} epochs{', with the L1 box loss' if exp.l1_loss else ''}), HSV jitter {exp.hsv_gains}, scale {exp.scale_range}, {exp.train_size} px"
        f" training windows of the scenes at the {exp.input_size} px input, CBAM {'on' if exp.attention else 'off'},"
        f" seed {exp.seed}{'; forward pass in bfloat16 (autocast)' if exp.bf16 else ''}"
        f"{', channels-last tensors' if exp.channels_last else ''}.",
        *([(f"- Network: variant `{exp.variant}` (the Ghost-YOLOv11n paper's Table 3), backbone widths {exp.widths}, neck/head width"
            f" {exp.neck_width}{f', neck path to stride 4 ({exp.stride4_width} wide)' if exp.stride4_width else ''},"
            f" classes {exp.classes}.")] if exp.task != "pattern" or exp.stride4_width else []),
        *([f"- Fine-tuned from `companion train --exp {exp.init_from}` (trained first by this command when missing);"
           f" learning rate {exp.learning_rate} here; started from {summary.get('initial_weights', 'its checkpoint')}"
           f"{'; BatchNorm folded into the convolutions and frozen' if exp.fold_bn else ''}."] if exp.init_from else []),
        f"- Training time: {summary['training_minutes']} min"
        f"{' (' + ', '.join(f'{k} {v} min' for k, v in summary['stages'].items()) + '; each stage timed on the machine that trained it)' if 'stages' in summary else ''};"
        f" last epoch's mean loss {last.get('loss')}.",
        f"- Full record: `{exp.output.with_suffix('.json').name}` (per-epoch losses and times).",
        ("- Licence: the project's (MIT); the weights derive from no third-party model; trained on the real frames"
         " above, CC BY 4.0: attribute them as the dataset's README asks." if exp.real_data else
         "- Licence: the project's (MIT); the weights derive from no third-party model."),
        "",
    ]
    path = exp.output.with_suffix(".md")
    path.write_text("\n".join(lines))
    return path
