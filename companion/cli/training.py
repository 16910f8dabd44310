"""The detectors' verbs: data (`make-dataset`), training (`train`), metrics (`eval`) and INT8
models (`quantize`)."""

from __future__ import annotations

import json
import sys

import click

from ..errors import CompanionError
from .common import fail, writable_output


@click.command("make-dataset")
@click.option("--task", type=click.Choice(["pattern", "drone"]), default="pattern", show_default=True,
              help="pattern: the landing pad's scenes; drone: multirotors against the sky (the ground observer)")
@click.option("--split", type=click.Choice(["train", "test"]), default="train", show_default=True,
              help="train: the training conditions; test: the held-out set (another seed, harder conditions)")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="default: the shipped model's training folder (pattern: its last stage's, data/pattern_train_seed4; "
                   "the earlier stages train on --seed 1 --images 8000 --out data/pattern_train), or data/<task>_test")
@click.option("--images", type=click.IntRange(1, 10**7), default=None, help="default: the experiment's count")
@click.option("--seed", type=click.IntRange(0, 2**32 - 1), default=None, help="default: the split's seed")
def make_dataset(task, split, out_dir, images, seed):
    """Render synthetic scenes with COCO labels: the pattern pad (copy-paste, the A-YOLOX paper's §3.1) or
    drones against the sky (320 px windows of the ground camera's frame; test: whole 1280x960 frames)."""
    import functools
    from pathlib import Path

    from ..training import experiment as E

    if task == "drone":
        from ..training import sky
        from ..training.drone_synthetic import write_dataset

        exp = E.EXPERIMENTS[E.DRONE_EXPERIMENTS[0]]
        train_set = (exp.data_dir, exp.train_images, exp.train_seed, functools.partial(write_dataset, conditions=sky.TRAIN))
        test_set = (E.DRONE_TEST_DIR, E.DRONE_TEST_IMAGES, E.DRONE_TEST_SEED,
                    functools.partial(write_dataset, conditions=sky.HARD, full_frame=True))
    else:
        from ..training.synthetic import HARD_CONDITIONS, TRAIN_CONDITIONS, write_dataset

        exp = E.EXPERIMENTS["ayolox"]
        train_set = (exp.data_dir, exp.train_images, exp.train_seed, functools.partial(write_dataset, conditions=TRAIN_CONDITIONS))
        test_set = (E.TEST_DIR, E.TEST_IMAGES, E.TEST_SEED, functools.partial(write_dataset, conditions=HARD_CONDITIONS))
    default_dir, default_images, default_seed, write = train_set if split == "train" else test_set
    out = Path(out_dir) if out_dir else default_dir
    path = write(out, images or default_images, default_seed if seed is None else seed)
    click.echo(f"wrote {path}")


@click.command()
@click.option("--exp", "exp_name", default="ayolox", show_default=True, help="experiment (companion/training/experiment.py)")
@click.option("--epochs", type=click.IntRange(1, 100000), default=None, help="override the experiment's epochs (quick trials)")
@click.option("--threads", type=click.IntRange(1, 64), default=None, help="torch threads (default: the experiment's)")
@click.option("--resume", is_flag=True, help="continue an interrupted run of the same recipe from its last epoch's checkpoint")
def train(exp_name, epochs, threads, resume):
    """Train a detector on CPU and export ONNX (needs the `train` extra: torch): the pattern pad's
    (ayolox, ablation-*) or the ground observer's drone detector (drone-silu, drone-relu, drone-ghost)."""
    import dataclasses

    from ..training.experiment import EXPERIMENTS

    if exp_name not in EXPERIMENTS:
        click.echo(f"error: unknown experiment {exp_name!r} (known: {', '.join(EXPERIMENTS)})", err=True)
        sys.exit(2)
    try:
        from ..training.checkpoint import ResumeError
        from ..training.trainer import train as run_training
    except ImportError as exc:
        click.echo(f"error: training needs torch: pip install -e '.[train]' ({exc})", err=True)
        sys.exit(2)
    exp = EXPERIMENTS[exp_name]
    if epochs is not None:
        exp = dataclasses.replace(exp, epochs=epochs)
    if threads is not None:
        exp = dataclasses.replace(exp, threads=threads)
    try:
        summary = run_training(exp, resume=resume)
    except ResumeError as exc:
        click.echo(f"error: {exc}", err=True)  # the checkpoint named, and why it cannot be used
        sys.exit(2)
    click.echo(f"wrote {exp.output} ({summary['parameters']} parameters, {summary['training_minutes']} min)")


@click.command("eval")
@click.option("--task", type=click.Choice(["pattern", "drone"]), default="pattern", show_default=True,
              help="pattern: the pad detectors (the A-YOLOX paper's Tables 4-5); drone: the ground observer's "
                   "detector variants and their INT8 models (the Ghost-YOLOv11n paper's Table 3)")
@click.option("--model", "models", multiple=True, type=click.Path(dir_okay=False),
              help="ONNX model(s); default: the task's shipped models (pattern: A-YOLOX and its no-CBAM baseline)")
@click.option("--test-dir", type=click.Path(file_okay=False), default=None, help="COCO test set; default: data/pattern_test "
              "or data/drone_test (rendered first if missing)")
@click.option("--threads", default=2, show_default=True, type=click.IntRange(1, 64), help="onnxruntime intra-op threads")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="also write the figures as JSON")
@click.option("--score", type=click.FloatRange(0, 1, min_open=True, max_open=True), default=0.3, show_default=True,
              help="drone task: the operating score threshold for P, R and F1 (mAP uses the whole curve)")
@click.option("--input-size", type=click.IntRange(64, 1280), default=None,
              help="pattern task: the network input the 320 px test scenes are letterboxed into; default: each "
                   "model's training input (from the JSON beside it; 320 without one). drone task: the input of "
                   "both test sets; default: 1280 for the synthetic 1280x960 frames, the observer's operating "
                   "input for the real ones")
def evaluate_models(task, models, test_dir, threads, json_out, score, input_size):
    """COCO metrics of the detector(s) on the held-out synthetic test set, and latency."""
    import dataclasses
    from pathlib import Path

    writable_output(json_out, "--json-out")
    if input_size is not None and input_size % 32:  # before any test set is rendered
        click.echo(f"error: --input-size {input_size}: must be a multiple of 32 (the network's largest stride)", err=True)
        sys.exit(2)
    from ..training.evaluation import evaluate_drone_models, evaluate_pad_models

    def note(text: str) -> None:
        click.echo(text, err=True)

    try:
        if task == "drone":
            rows = evaluate_drone_models(models, test_dir, threads, score, input_size, click.echo, note)
        else:
            rows = evaluate_pad_models(models, test_dir, threads, input_size, click.echo, note)
    except CompanionError as exc:
        fail(exc)
    if json_out:
        Path(json_out).write_text(json.dumps([dataclasses.asdict(r) for r in rows], indent=1, default=str))


@click.command()
@click.option("--exp", "exp_names", multiple=True, help="experiment(s) to quantize; default: the drone detector's three")
def quantize(exp_names):
    """INT8 (QDQ, per-channel, static; onnxruntime) of trained detector(s), for the edge."""
    from ..training import experiment as E

    try:
        from ..training.quantize import quantize as run_quantize
    except ImportError as exc:
        click.echo(f"error: quantizing needs onnx: pip install -e '.[train]' ({exc})", err=True)
        sys.exit(2)
    names = exp_names or E.DRONE_EXPERIMENTS
    unknown = [n for n in names if n not in E.EXPERIMENTS or E.EXPERIMENTS[n].quantized is None]
    if unknown:
        click.echo(f"error: no INT8 model for {', '.join(unknown)} (known: {', '.join(E.DRONE_EXPERIMENTS)})", err=True)
        sys.exit(2)
    for n in names:
        exp = E.EXPERIMENTS[n]
        try:
            record = run_quantize(exp, f"companion quantize --exp {n}")
        except FileNotFoundError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(2)
        click.echo(f"wrote {exp.quantized} ({record['seconds']} s; {len(record['float_nodes'])} nodes left in float)")


# the verbs this module adds to `companion` (companion/cli/__init__.py)
COMMANDS = (make_dataset, train, evaluate_models, quantize)
