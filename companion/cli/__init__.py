"""`companion` command line: thin verbs over the library.

    companion run --mission M --connect URL [--camera SPEC]   land a real vehicle (now or on its trigger)
    companion sim --mission M [--scenario S] [--json]         the same landing, simulated
    companion safety-study [--runs N]                         seeded random safety scenarios, one table
    companion campaign --spec FILE [--workers N]              a randomized campaign of landings with faults (Ray)
    companion replay VIDEO --mission M                        the perception on a recorded flight
    companion bench | ranging | report DIR | reference        figures, and the configuration reference
    companion calibrate | make-board | make-pad               camera calibration, printable sheets
    companion make-dataset | train | eval | quantize          the detectors (pattern pad, drones): data, training, metrics, INT8
    companion observe --config C [--sim S]                    ground observer node: drones -> ADSB_VEHICLE

The verbs live by concern: `flight` (run, sim, replay, report, bench, safety-study, campaign), `observer`
(observe, ranging), `tools` (calibrate, make-board, make-pad, reference) and `training`
(make-dataset, train, eval, quantize); `common` holds what they share.
"""

from __future__ import annotations

import logging
import sys

import click

from ..errors import CompanionError
from . import flight, observer, tools, training
from .common import fail

log = logging.getLogger("companion")

# The optional packages (pyproject.toml's extras) and the extra that brings each: the drone's
# base install runs `companion run` without them.
EXTRA_OF_MODULE = {"skimage": "sim", "matplotlib": "print", "PIL": "print", "pycocotools": "eval",
                   "torch": "train", "onnx": "train", "ray": "campaign"}


class OneLineErrors(click.Group):
    """Every error a user can cause ends in one line on stderr and its exit code (2 for bad input),
    never a traceback; `--log-level debug` shows the traceback too."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        debug = "debug" in (args if args is not None else sys.argv[1:])
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.exceptions.Exit as exc:
            sys.exit(exc.exit_code)
        except click.Abort:
            click.echo("aborted", err=True)
            sys.exit(1)
        except click.UsageError as exc:
            if debug:
                log.exception("usage error")
            click.echo(f"error: {exc.format_message()}", err=True)
            sys.exit(exc.exit_code)
        except CompanionError as exc:
            if debug:
                log.exception("error")
            fail(exc)
        except ModuleNotFoundError as exc:  # a verb of an extra the base install leaves out
            if debug:
                log.exception("missing package")
            extra = EXTRA_OF_MODULE.get((exc.name or "").split(".")[0])
            hint = f": pip install 'companion[{extra}]'" if extra else ""
            click.echo(f"error: this needs the Python package {exc.name!r}, not installed{hint}", err=True)
            sys.exit(1)
        except OSError as exc:  # an --out or --record-dir that cannot be written, a name too long
            if debug:
                log.exception("error")
            where = f"{exc.filename}: " if exc.filename else ""
            click.echo(f"error: {where}{exc.strerror or exc}", err=True)
            sys.exit(2)
        sys.exit(rv if isinstance(rv, int) else 0)


@click.group(cls=OneLineErrors)
@click.option("--log-level", default="warning", type=click.Choice(["debug", "info", "warning", "error"]),
              show_default=True)
@click.pass_context
def main(ctx: click.Context, log_level: str) -> None:
    """Precision landing companion for MAVLink multicopters."""
    ctx.obj = {"log_level": log_level}


for _module in (flight, observer, tools, training):
    for _command in _module.COMMANDS:
        main.add_command(_command)
