"""The checkpoint written after every epoch, and whether a run may resume from it (the same recipe,
not finished). Needs torch."""

from __future__ import annotations

from dataclasses import MISSING, asdict, fields
from pathlib import Path

import torch

from .experiment import Experiment


class ResumeError(ValueError):
    """A checkpoint that this experiment cannot continue from (the message says why)."""


# Recipe fields that do not change the result, so a run may resume with others.
RESUMABLE_CHANGES = ("threads", "cache_scenes")


# Fields that name a run and where it is written, not what it learns: a stage's checkpoint counts
# as that stage's whatever they say (it may have been trained under another name).
NAMING_FIELDS = ("name", "output", "quantized")


def checkpoint_path(exp: Experiment) -> Path:
    """Written after every epoch: the EMA weights ("model") and the whole training state ("state")."""
    return exp.data_dir / f"{exp.name}-last.pt"


def recipe_of(exp: Experiment) -> dict:
    return {k: str(v) for k, v in asdict(exp).items() if k not in RESUMABLE_CHANGES}


def read_checkpoint(path: Path) -> tuple[dict, dict | None]:
    """(the saved dict, its training state or None for a weights-only file)."""
    try:
        saved = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a truncated or foreign file: say which
        raise ResumeError(f"{path}: not a readable checkpoint ({exc})") from exc
    return saved, saved.get("state") if isinstance(saved, dict) else None


def recipe_changes(saved_recipe: dict, exp: Experiment, ignore: tuple[str, ...] = ()) -> list[str]:
    now = recipe_of(exp)
    # A checkpoint written before a field existed was trained with that field's default.
    defaults = {f.name: str(f.default) for f in fields(Experiment) if f.default is not MISSING}
    keys = sorted((saved_recipe.keys() | now.keys()) - set(ignore))
    return [f"{k}: checkpoint {saved_recipe.get(k, defaults.get(k))!r}, now {now.get(k)!r}" for k in keys
            if saved_recipe.get(k, defaults.get(k)) != now.get(k)]


def load_resume_state(exp: Experiment) -> dict:
    path = checkpoint_path(exp)
    if not path.is_file():
        raise ResumeError(f"{path}: no checkpoint to resume from (train without --resume)")
    saved, state = read_checkpoint(path)
    if state is None:
        raise ResumeError(f"{path}: holds weights only, no training state (an older trainer wrote it); train from the start")
    changed = recipe_changes(state["recipe"], exp)
    if changed:
        raise ResumeError(f"{path}: written by another recipe ({'; '.join(changed)})")
    if state["epoch"] >= exp.epochs:
        raise ResumeError(f"{path}: already holds all {exp.epochs} epochs; nothing to resume")
    return {**state, "ema": saved["model"]}
