"""The settings of a training run, in one place (YOLOX keeps its "exps" apart the same way).

`companion train --exp NAME` renders the data it needs (seeded) and trains; the numbers here
are the whole recipe, so that a run can be repeated exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from .. import assets

REPO = Path(__file__).resolve().parents[2]
PAD_MODEL_DIR = assets.models() / "pad"
DRONE_MODEL_DIR = assets.models() / "drone"


@dataclass(frozen=True)
class Experiment:
    name: str
    attention: bool = True  # CBAM in the backbone (off: the Table 4 baseline)
    task: str = "pattern"  # pattern: the landing pad (synthetic); drone: multirotors against the sky (drone_synthetic)
    classes: tuple[str, ...] = ("pad", "marker")
    variant: str = "silu"  # network.VARIANTS: silu, relu, ghost (the Ghost-YOLOv11n paper's Table 3)
    widths: tuple[int, ...] = (16, 24, 48, 80, 112)  # backbone stages
    neck_width: int = 48
    stride4_width: int = 0  # > 0: the neck's path down to stride 4 and back (network.PAFPN), this wide
    flops_size: int = 320  # the input size GFLOPs are counted at
    label_min_px: float = 6.0  # smaller labels are ignore regions
    ignore_min_px: float = 3.0  # smaller still: dropped
    label_min_visible: float = 0.6  # less of it inside the window: an ignore region
    mosaic_scale: float = 0.5  # the 2x2 mosaic canvas is scaled by this (times the scale jitter)
    input_size: int = 320  # the exported model's input
    train_size: int = 256  # training windows, cut from the 320 px scenes at their own pixel scale
    epochs: int = 15
    batch_size: int = 32
    learning_rate: float = 3e-3  # AdamW, peak, after a linear warm-up
    weight_decay: float = 0.05
    warmup_epochs: float = 1.0
    ema_decay: float = 0.999
    mosaic_probability: float = 0.5
    no_mosaic_last_epochs: int = 4  # YOLOX turns mosaic off for the last epochs
    l1_loss: bool = False  # YOLOX's L1 box term in those last epochs
    hsv_gains: tuple[float, float, float] = (0.015, 0.6, 0.4)
    scale_range: tuple[float, float] = (0.6, 1.4)
    train_images: int = 8000
    train_seed: int = 1
    seed: int = 0
    threads: int = 2
    # CPU speed-ups (off for the recipes trained before them, so that those rebuild as trained):
    # channels_last: NHWC tensors, for which oneDNN has faster convolution kernels (the same
    # arithmetic, in another order); bf16: the network's forward pass in bfloat16 under autocast
    # (weights, optimizer, EMA and loss stay float32), fast on CPUs with AMX or AVX512-BF16 and
    # emulated, slowly, elsewhere. Both: forward + backward of 32 images at 256 px, 0.86 -> 0.41 s
    # on this project's 2-core Xeon (AMX).
    channels_last: bool = False
    bf16: bool = False
    # Decode and resize the scenes once, into a memory-mapped file beside them (input_size² x 3
    # bytes each: 4.2 GB for the 8,000 pattern scenes at 416 px), instead of at every load: the
    # same pixels, so the same model, from cheaper steps.
    cache_scenes: bool = False
    data_dir: Path = REPO / "data" / "pattern_train"
    output: Path = field(default=PAD_MODEL_DIR / "pattern-ayolox.onnx")
    quantized: Path | None = None  # the INT8 model (`companion quantize`), if the experiment has one
    # A fine-tuning stage: start from the final EMA weights of this experiment (trained first when
    # its checkpoint is missing or unfinished) instead of from random weights.
    init_from: str | None = None
    # Fold BatchNorm into the convolutions and keep it frozen in this stage (fine-tuning the network
    # as exported): the stage may then start from its parent's ONNX export as well as from its checkpoint.
    fold_bn: bool = False
    calibration_images: int = 100
    # Real frames trained on beside the synthetic scenes (drone task): the export's folder, split by
    # drone_real (the validation groups are never trained on), each frame real_repeat times per
    # epoch, letterboxed at real_input_size (their own 640x480 pixel scale).
    real_data: Path | None = None
    real_repeat: int = 1
    real_input_size: int = 640
    window_shift: float = 0.2  # a training window's centre moves up to this share of the scene from its centre
    focus_probability: float = 0.0  # a window cut around a labelled object this often (outside mosaics)


def write_training_set(exp: Experiment, progress: bool = True) -> Path:
    """The experiment's training scenes (seeded), rendered by its task's renderer."""
    if exp.task == "drone":
        from .drone_synthetic import write_dataset as write_drones

        return write_drones(exp.data_dir, exp.train_images, exp.train_seed, progress=progress)
    from .synthetic import write_dataset

    return write_dataset(exp.data_dir, exp.train_images, exp.train_seed, progress=progress)


# The held-out test set: another seed and the harder conditions (see synthetic.HARD_CONDITIONS).
TEST_IMAGES = 1000
TEST_SEED = 2
TEST_DIR = REPO / "data" / "pattern_test"

# The shipped model, and the A-YOLOX paper's Table 4 ablation (CBAM on / off) as a pair with one shorter
# recipe: the pair is the controlled comparison; the shipped model has the longer schedule.
# The shipped model is trained in three stages, on the 320 px scenes enlarged to 416 px: the
# detector cuts a 320 px window around the pad at full resolution and enlarges it 1.3x into its
# 416 px input (PatternPadConfig.tracking_window_px), so that a small pattern a few pixels wide
# spans more of the stride-8 grid (the misses and loose boxes were the smallest patterns and pads).
# ayolox-base: 44 epochs on 256 px windows of those scenes (cheap steps; mosaic off and the L1 box
# loss for the last 5). ayolox-whole: 4 epochs from those weights on whole scenes, the exported
# input: a pad that fills the view is seen whole only there (shipped as `ayolox` until 2026-12-18).
# ayolox: 4 epochs from those weights, BatchNorm folded and frozen, on 16,000 scenes of another
# seed that the earlier stages never saw (more scenes rather than more passes over the same ones),
# in float32 (no bfloat16 in hardware on the AMD machine it was trained on).
# (9 whole-scene epochs instead of 4 scored lower: mAP 68.6 against 69.4 %, the small boxes looser.)
# (A neck path down to stride 4, stride4_width=32, 0.44 M, scored lower too: mAP 69.1, 16.2 ms per frame.)
# (Backbone and neck 1.25x wider, widths 20/30/60/100/140 and neck 60, left untrained: exported
# untrained, its network takes 1.4-1.75x the shipped one's time on the 2-core AMD EPYC, 19-26 ms at the
# 416 input, past the 15 ms per-frame budget there.)
ABLATION_EPOCHS = 2
PAD_INPUT = 416
EXPERIMENTS = {
    "ayolox-base": Experiment("ayolox-base", epochs=44, no_mosaic_last_epochs=5, l1_loss=True, input_size=PAD_INPUT,
                              flops_size=PAD_INPUT, channels_last=True, bf16=True, cache_scenes=True,
                              output=REPO / "data" / "pattern_train" / "ayolox-base.onnx"),
    "ayolox-whole": Experiment("ayolox-whole", init_from="ayolox-base", epochs=4, no_mosaic_last_epochs=4, l1_loss=True,
                               learning_rate=1e-3, warmup_epochs=0.05, input_size=PAD_INPUT, train_size=PAD_INPUT,
                               flops_size=PAD_INPUT, channels_last=True, bf16=True, cache_scenes=True,
                               output=REPO / "data" / "pattern_train" / "ayolox-whole.onnx"),
    "ayolox": Experiment("ayolox", init_from="ayolox-whole", fold_bn=True, epochs=4, no_mosaic_last_epochs=4,
                         l1_loss=True, learning_rate=5e-4, warmup_epochs=0.05, input_size=PAD_INPUT,
                         train_size=PAD_INPUT, flops_size=PAD_INPUT, channels_last=True, cache_scenes=True,
                         train_images=16000, train_seed=4, data_dir=REPO / "data" / "pattern_train_seed4"),
    "ablation-cbam": Experiment("ablation-cbam", epochs=ABLATION_EPOCHS, output=PAD_MODEL_DIR / "ablation" / "cbam.onnx"),
    "ablation-no-cbam": Experiment("ablation-no-cbam", attention=False, epochs=ABLATION_EPOCHS,
                                   output=PAD_MODEL_DIR / "ablation" / "no-cbam.onnx"),
}
# The ground observer's drone detector (the Ghost-YOLOv11n paper's Table 3): the three variants with one recipe,
# so that the comparison is controlled. Trained on 256 px windows at the pixel scale they are run
# at: of the synthetic 1280x960 skies (320 px scenes) and of the real 640x480 frames
# (datasets/drone-real-train, its training groups twice per epoch: a third of the windows). The
# synthetic skies alone gave AP50 2 % on real frames: the domain gap was the whole gap.
DRONE_TEST_IMAGES = 600
DRONE_TEST_SEED = 12
DRONE_TEST_DIR = REPO / "data" / "drone_test"
DRONE_INPUT = 1280  # the synthetic test frames' (1280x960) native scale
DRONE_REAL_DATA = REPO / "datasets" / "drone-real-train"


def _drone(variant: str) -> tuple[Experiment, ...]:
    """The variant's three stages: 8 epochs from random weights; 3 at a lower rate from those,
    with the real frames once per epoch (more of each window of sky per step); 2 more on 8,000
    synthetic skies of another seed (more skies rather than more passes over the same ones)."""
    out = DRONE_MODEL_DIR / f"drone-{variant}.onnx"
    data = REPO / "data" / "drone_train"
    base = Experiment(f"drone-{variant}-base", attention=False, task="drone", classes=("drone",), variant=variant,
                      widths=(8, 16, 24, 40, 64), neck_width=24, flops_size=640, label_min_px=4.0,
                      ignore_min_px=2.0, mosaic_scale=1.0, scale_range=(0.75, 1.33), epochs=8, batch_size=32,
                      no_mosaic_last_epochs=2, learning_rate=4e-3, train_images=6000, train_seed=11, seed=0,
                      data_dir=data, real_data=DRONE_REAL_DATA, real_repeat=2,
                      output=data / f"drone-{variant}-base.onnx")
    mixed = replace(base, name=f"drone-{variant}-mixed", init_from=base.name, epochs=3, learning_rate=1e-3,
                    warmup_epochs=0.05, no_mosaic_last_epochs=1, real_repeat=1, output=data / f"drone-{variant}-mixed.onnx")
    return base, mixed, replace(mixed, name=f"drone-{variant}", init_from=mixed.name, epochs=2, learning_rate=5e-4,
                                train_images=8000, train_seed=13, data_dir=REPO / "data" / "drone_train_seed13",
                                output=out, quantized=out.with_name(f"drone-{variant}-int8.onnx"))


EXPERIMENTS.update({e.name: e for v in ("silu", "relu", "ghost") for e in _drone(v)})
DRONE_EXPERIMENTS = ("drone-silu", "drone-relu", "drone-ghost")
DRONE_SHIPPED = "drone-ghost"  # the observer's default model

# Stages that other experiments start from: trained on the way, not shipped or evaluated by default.
STAGES = {e.init_from for e in EXPERIMENTS.values() if e.init_from}
