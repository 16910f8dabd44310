"""The settings of a training run, in one place (YOLOX keeps its "exps" apart the same way).

`companion train --exp NAME` renders the data it needs (seeded) and trains; the numbers here
are the whole recipe, so that a run can be repeated exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PAD_MODEL_DIR = REPO / "models" / "pad"


@dataclass(frozen=True)
class Experiment:
    name: str
    attention: bool = True  # CBAM in the backbone (off: the Table 4 baseline)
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
    hsv_gains: tuple[float, float, float] = (0.015, 0.6, 0.4)
    scale_range: tuple[float, float] = (0.6, 1.4)
    train_images: int = 8000
    train_seed: int = 1
    seed: int = 0
    threads: int = 2
    data_dir: Path = REPO / "data" / "pattern_train"
    output: Path = field(default=PAD_MODEL_DIR / "pattern-ayolox.onnx")


# The held-out test set: another seed and the harder conditions (see synthetic.HARD_CONDITIONS).
TEST_IMAGES = 1000
TEST_SEED = 2
TEST_DIR = REPO / "data" / "pattern_test"

# The shipped model, and seed 000's Table 4 ablation (CBAM on / off) as a pair with one shorter
# recipe: the pair is the controlled comparison; the shipped model has the longer schedule.
ABLATION_EPOCHS = 2
EXPERIMENTS = {
    "ayolox": Experiment("ayolox", epochs=15),
    "ablation-cbam": Experiment("ablation-cbam", epochs=ABLATION_EPOCHS, output=PAD_MODEL_DIR / "ablation" / "cbam.onnx"),
    "ablation-no-cbam": Experiment("ablation-no-cbam", attention=False, epochs=ABLATION_EPOCHS,
                                   output=PAD_MODEL_DIR / "ablation" / "no-cbam.onnx"),
}
