"""What the verbs share: logging, the one-line failure, the landing's phase printer and signal
handling, and the check of an output's place."""

from __future__ import annotations

import asyncio
import logging
import os
import signal
import sys
import time
from pathlib import Path

import click

from ..errors import CompanionError


def setup_logging(level: str, stream=sys.stderr) -> None:
    logging.basicConfig(level=getattr(logging, level.upper()), stream=stream,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    # The landing's own transitions are printed by the phase printer, not twice.
    logging.getLogger("companion.landing").setLevel(logging.WARNING)


def fail(exc: CompanionError):
    click.echo(f"error: {exc}", err=True)
    sys.exit(exc.exit_code)


def stop_on_signals() -> asyncio.Event:
    """An event set by SIGTERM or SIGINT: the landing then hands the vehicle to its fallback."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    return stop


class PhasePrinter:
    """Prints each phase as it starts, with the time since the landing began."""

    def __init__(self, stream) -> None:
        self.stream = stream
        self.t0 = time.monotonic()

    def __call__(self, phase, reason: str) -> None:
        click.echo(f"[{time.monotonic() - self.t0:6.1f} s] {phase.value:<15} {reason}", file=self.stream)


def stopped_cleanly(result) -> bool:
    """Asked to stop (SIGTERM), and the vehicle was handed to its fallback: a clean exit."""
    return result.outcome.value == "fallback" and result.reason == "companion asked to stop"


def writable_output(path: str | None, option: str, is_folder: bool = False) -> None:
    """An output's place must be a folder this process may write into (the first one that exists
    on the way up, as missing ones are made): checked before the work whose result goes there."""
    if path is None:
        return
    target = Path(path)
    if is_folder and target.exists() and not target.is_dir():
        raise click.BadParameter(f"{path!r}: exists and is not a folder", param_hint=option)
    if not is_folder and target.is_dir():
        raise click.BadParameter(f"{path!r}: is a folder, not a file", param_hint=option)
    place = target if is_folder else target.parent
    while not place.exists() and place != place.parent:
        place = place.parent
    if not place.is_dir():
        raise click.BadParameter(f"{path!r}: {place} is not a folder", param_hint=option)
    if not os.access(place, os.W_OK | os.X_OK):
        raise click.BadParameter(f"{path!r}: {place} is not writable", param_hint=option)
