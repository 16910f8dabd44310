"""Training of the pattern-pad detector on CPU, and its ONNX export (the A-YOLOX paper's §3.2).

The loop here; the parts beside it: `data`, `losses` (SimOTA), `ema`, `checkpoint`,
`export`. YOLOX's recipe at a small scale: SimOTA label assignment, IoU loss for the boxes and binary
cross-entropy for objectness and classes, mosaic and colour augmentation (mosaic off for the
last epochs), an exponential moving average of the weights, a cosine learning rate after a
warm-up. Everything is seeded: the same command gives the same model. Needs torch.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from dataclasses import asdict, replace

import torch
from torch import nn

from .checkpoint import (
    NAMING_FIELDS,
    ResumeError,
    checkpoint_path,
    load_resume_state,
    read_checkpoint,
    recipe_changes,
    recipe_of,
)
from .data import collate, training_data
from .ema import ModelEMA
from .experiment import Experiment, write_training_set
from .export import cpu_name, export_onnx, export_record, gflops, weights_from_onnx, write_provenance
from .losses import detection_loss
from .network import VARIANTS, PatternDetector, fold_batchnorm, freeze_batchnorm, grids, parameter_count

log = logging.getLogger("companion.training")


def _param_groups(model: nn.Module, weight_decay: float):
    decay, no_decay = [], []
    for p in model.parameters():
        (no_decay if p.ndim <= 1 else decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


def native_bfloat16() -> bool:
    """Whether this CPU computes bfloat16 in hardware (else oneDNN emulates it, slowly)."""
    probes = [getattr(torch.cpu, name, None) for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported")]
    return any(probe() for probe in probes if probe is not None)


def _stage_weights(exp: Experiment, progress: bool) -> tuple[dict, float, str]:
    """The final EMA weights of exp.init_from, the minutes they took, and where they came from:
    from its checkpoint when that holds the whole recipe; for a stage that folds BatchNorm
    (exp.fold_bn), else from its ONNX export when that names the recipe (the same folded
    weights); else trained (resumed, when it stopped part-way) first."""
    from .experiment import EXPERIMENTS

    if exp.init_from not in EXPERIMENTS:
        raise ResumeError(f"{exp.name}: init_from {exp.init_from!r} is not an experiment (known: {', '.join(EXPERIMENTS)})")
    parent = replace(EXPERIMENTS[exp.init_from], threads=exp.threads)
    path = checkpoint_path(parent)
    saved, state = read_checkpoint(path) if path.is_file() else (None, None)
    if state is not None:
        changed = recipe_changes(state["recipe"], parent, ignore=NAMING_FIELDS)
        if changed:
            raise ResumeError(f"{path}: not a checkpoint of the {parent.name} recipe ({'; '.join(changed)}); "
                              "delete it to train that stage again")
        if state["epoch"] >= parent.epochs:
            log.info("%s starts from %s (%d epochs, %.1f min)", exp.name, path, state["epoch"], state["minutes"])
            return saved["model"], float(state["minutes"]), f"its checkpoint `{path.name}`"
    record = export_record(parent) if exp.fold_bn and state is None else None
    if record is not None:
        sha = hashlib.sha256(parent.output.read_bytes()).hexdigest()
        log.info("%s starts from %s (the export of %s, sha256 %s)", exp.name, parent.output, parent.name, sha[:12])
        weights = weights_from_onnx(build_model(parent), parent.output).state_dict()
        return weights, float(record["training_minutes"]), f"its ONNX export (sha256 `{sha}`, BatchNorm folded)"
    log.info("%s starts from %s: training that stage first", exp.name, parent.name)
    summary = train(parent, progress, resume=state is not None)
    return read_checkpoint(path)[0]["model"], float(summary["training_minutes"]), f"its checkpoint `{path.name}`"


def train(exp: Experiment, progress: bool = True, resume: bool = False) -> dict:
    """Render the training set if it is missing, train, export ONNX; returns a summary.

    resume: continue from the checkpoint of an interrupted run of the same recipe; the result is
    the one the uninterrupted run gives (optimizer, EMA, step and data order are restored).
    A fine-tuning stage (exp.init_from) starts from that experiment's weights; its time counts in."""
    from tqdm import tqdm

    torch.set_num_threads(exp.threads)
    if exp.bf16 and not native_bfloat16():
        log.warning("%s: this CPU has no bfloat16 instructions (AMX or AVX512-BF16; torch sees %s), so the "
                    "recipe's bfloat16 forward pass is emulated, about 6.5x slower per step than float32 "
                    "(32 images at 256 px, forward + backward: 4.8 against 0.72 s on a 2-core AMD EPYC, Zen 3). "
                    "The recipe is kept, as the shipped model was trained; expect the training to take that "
                    "much longer", exp.name,
                    torch.backends.cpu.get_cpu_capability())
    state = load_resume_state(exp) if resume else None
    initial, stage_minutes, initial_source = _stage_weights(exp, progress) if exp.init_from else (None, 0.0, "")
    torch.manual_seed(exp.seed)
    if not (exp.data_dir / "annotations.json").is_file():
        write_training_set(exp, progress)
    data = training_data(exp, progress)
    order = torch.Generator().manual_seed(exp.seed)  # the data order; part of the resumable state
    # Batches are made in this process: on two cores a loader process stalls both of torch's threads
    # (a step took 0.76 s with one, 0.56 s without). The augmentation is seeded per image, so the
    # batches are the same either way.
    loader = torch.utils.data.DataLoader(data, batch_size=exp.batch_size, shuffle=True, num_workers=0, collate_fn=collate,
                                         drop_last=True, generator=order, persistent_workers=False)
    model = build_model(exp)
    if initial is not None:
        model.load_state_dict(initial)
    if exp.fold_bn:
        fold_batchnorm(model)
    if exp.channels_last:
        model = model.to(memory_format=torch.channels_last)
    ema = ModelEMA(model, exp.ema_decay)
    opt = torch.optim.AdamW(_param_groups(model, exp.weight_decay), lr=exp.learning_rate)
    cells, strides = grids(exp.train_size)
    steps_per_epoch = len(loader)
    total = exp.epochs * steps_per_epoch
    warmup = int(exp.warmup_epochs * steps_per_epoch)
    step, first_epoch, minutes_before, history = 0, 0, 0.0, []
    if state is not None:
        model.load_state_dict(state["model"])
        ema.ema.load_state_dict(state["ema"])
        ema.updates = state["ema_updates"]
        opt.load_state_dict(state["optimizer"])
        order.set_state(state["order_rng"])
        torch.set_rng_state(state["torch_rng"])
        step, first_epoch, minutes_before, history = state["step"], state["epoch"], state["minutes"], state["history"]
        log.info("resuming %s after epoch %d/%d", exp.name, first_epoch, exp.epochs)
    started = time.perf_counter()
    for epoch in range(first_epoch, exp.epochs):
        data.epoch = epoch
        data.mosaic = epoch < exp.epochs - exp.no_mosaic_last_epochs
        model.train()
        if exp.fold_bn:
            freeze_batchnorm(model)
        use_l1 = exp.l1_loss and not data.mosaic
        sums = {"loss": 0.0, "box": 0.0, "obj": 0.0, "cls": 0.0, "l1": 0.0}
        bar = tqdm(loader, desc=f"{exp.name} epoch {epoch + 1}/{exp.epochs}", unit="batch", disable=not progress, leave=False)
        for images, targets in bar:
            lr = exp.learning_rate * (step / max(warmup, 1) if step < warmup else
                                      0.5 * (1 + math.cos(math.pi * (step - warmup) / max(total - warmup, 1))) * 0.95 + 0.05)
            for g in opt.param_groups:
                g["lr"] = lr
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=exp.bf16):
                out = model(images.contiguous(memory_format=torch.channels_last) if exp.channels_last else images)
            # the loss (label assignment, IoUs, L1) in float32 whatever the network ran in
            loss, parts = detection_loss(out.float(), targets, cells, strides, len(exp.classes), use_l1)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            ema.update(model)
            step += 1
            value = loss.item()
            sums["loss"] += value
            for k, v in parts.items():
                sums[k] += v
            bar.set_postfix(loss=f"{value:.3f}", lr=f"{lr:.2e}")
        means = {k: round(v / steps_per_epoch, 4) for k, v in sums.items()}
        minutes = minutes_before + (time.perf_counter() - started) / 60
        history.append({"epoch": epoch + 1, **means, "minutes": round(minutes, 1)})
        log.info("epoch %d/%d %s", epoch + 1, exp.epochs, history[-1])
        if progress:
            tqdm.write(f"epoch {epoch + 1}/{exp.epochs}: {history[-1]}")
        # the EMA weights are "model" (what an export reads); "state" is the rest of what a resume needs
        snapshot = {"epoch": epoch + 1, "step": step, "minutes": minutes, "history": history, "recipe": recipe_of(exp),
                    "model": model.state_dict(), "ema_updates": ema.updates, "optimizer": opt.state_dict(),
                    "order_rng": order.get_state(), "torch_rng": torch.get_rng_state()}
        # written beside, then moved: an interruption while saving leaves the previous epoch's file whole
        path = checkpoint_path(exp)
        torch.save({"model": ema.ema.state_dict(), "epoch": epoch + 1, "state": snapshot}, path.with_suffix(".tmp"))
        path.with_suffix(".tmp").replace(path)
    minutes = minutes_before + (time.perf_counter() - started) / 60
    export_onnx(ema.ema, exp)
    summary = {"experiment": {k: str(v) for k, v in asdict(exp).items()}, "parameters": parameter_count(model),
               "gflops": round(gflops(ema.ema, exp.flops_size), 3), "gflops_input": exp.flops_size,
               "training_minutes": round(stage_minutes + minutes, 1),
               "history": history, "torch": torch.__version__, "cpu": cpu_name()}
    if exp.init_from:
        summary["stages"] = {exp.init_from: round(stage_minutes, 1), exp.name: round(minutes, 1)}
        summary["initial_weights"] = initial_source
    exp.output.with_suffix(".json").write_text(json.dumps(summary, indent=1))
    write_provenance(exp, summary)
    return summary


def build_model(exp: Experiment) -> PatternDetector:
    return PatternDetector(len(exp.classes), exp.attention, VARIANTS[exp.variant], exp.widths, exp.neck_width,
                           exp.stride4_width)
