"""Before a first flight: camera calibration (`calibrate`), the printable sheets (`make-board`,
`make-pad`) and the configuration reference (`reference`)."""

from __future__ import annotations

import time

import click

from ..config import ARUCO_DICTIONARIES, ARUCO_DICTIONARY_SIZES, load_mission
from ..errors import CompanionError
from .common import fail, writable_output


def _board_spec(board: str, squares: str, square_mm: float, marker_mm: float, dictionary: str):
    from ..calibration import BoardSpec

    try:
        sx, sy = (int(v) for v in squares.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected COLSxROWS such as 7x5, got {squares!r}", param_hint="--squares") from None
    if not (2 <= sx <= MAX_BOARD_SQUARES and 2 <= sy <= MAX_BOARD_SQUARES):
        raise click.BadParameter(f"{squares!r}: each side needs 2 to {MAX_BOARD_SQUARES} squares", param_hint="--squares")
    if board == "charuco" and sx * sy // 2 > ARUCO_DICTIONARY_SIZES[dictionary]:
        raise click.BadParameter(f"{squares!r}: a ChArUco board of {sx}x{sy} squares needs {sx * sy // 2} markers, more "
                                 f"than {dictionary} has ({ARUCO_DICTIONARY_SIZES[dictionary]})", param_hint="--squares")
    if max(sx, sy) * square_mm > MAX_SHEET_MM:
        raise click.BadParameter(f"{square_mm:g}: {max(sx, sy)} squares of {square_mm:g} mm make a sheet over "
                                 f"{MAX_SHEET_MM / 1000:g} m", param_hint="--square-mm")
    if board == "charuco" and not marker_mm < square_mm:
        raise click.BadParameter(f"marker size {marker_mm} mm must be smaller than the square size {square_mm} mm",
                                 param_hint="--marker-mm")
    return BoardSpec(board, sx, sy, square_mm / 1000.0, marker_mm / 1000.0, dictionary)


MAX_BOARD_SQUARES = 40
MAX_SHEET_MM = 1200.0  # a printed sheet up to A0; 300 dpi images of larger ones exhaust memory
MAX_SHEET_PIXELS = 30000  # per side of a printable PNG


BOARD_OPTIONS = [
    click.option("--board", type=click.Choice(["charuco", "checkerboard"]), default="charuco", show_default=True),
    click.option("--squares", default="7x5", show_default=True, help="squares across x down"),
    click.option("--square-mm", type=click.FloatRange(min=0, min_open=True, max=1000), default=30.0, show_default=True),
    click.option("--marker-mm", type=click.FloatRange(min=0, min_open=True, max=1000), default=22.0, show_default=True,
                 help="ChArUco marker side"),
    click.option("--dictionary", default="DICT_4X4_50", show_default=True, type=click.Choice(ARUCO_DICTIONARIES)),
]


def board_options(f):
    for opt in reversed(BOARD_OPTIONS):
        f = opt(f)
    return f


@click.command()
@click.option("--images", "images_dir", type=click.Path(file_okay=False), help="folder of calibration images")
@click.option("--camera", "camera_spec", default=None, help="or a live camera (VideoCapture source)")
@click.option("--views", default=25, show_default=True, type=click.IntRange(1, 1000), help="live camera: views to collect")
@board_options
@click.option("--model", type=click.Choice(["simple", "standard", "full"]), default="standard", show_default=True,
              help="distortion: simple = k1, k2; standard = k1, k2, p1, p2, k3; full = rational")
@click.option("--max-rms", type=click.FloatRange(min=0, min_open=True, max=1e6), default=1.0, show_default=True, help="refuse a calibration worse than this (px)")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="camera YAML to write")
def calibrate(images_dir, camera_spec, views, board, squares, square_mm, marker_mm, dictionary, model, max_rms, out_path):
    """Calibrate a camera from board views and write its camera file."""
    from pathlib import Path

    from ..calibration import calibrate_views, check_and_write, load_images

    spec = _board_spec(board, squares, square_mm, marker_mm, dictionary)
    writable_output(out_path, "--out")
    if images_dir is None and camera_spec is not None:
        from ..sensors.frames import VideoCaptureSource

        problem = VideoCaptureSource(camera_spec).probe()
        if problem:
            raise click.BadParameter(f"{camera_spec!r}: {problem}", param_hint="--camera")
    try:
        if images_dir:
            images, names = load_images(Path(images_dir))
        elif camera_spec is not None:
            images, names = _collect_live_views(camera_spec, spec, views), None
        else:
            raise click.UsageError("give --images DIR or --camera SOURCE")
        cal = calibrate_views(images, spec, model, names)
        check_and_write(cal, Path(out_path), max_rms)
    except CompanionError as exc:
        fail(exc)
    k = cal.camera_matrix
    click.echo(f"{cal.views_used}/{cal.views_total} views, RMS reprojection error {cal.rms_px:.3f} px, "
               f"board seen over {cal.coverage_fraction * 100:.0f} % of the image")
    if cal.coverage_fraction < 0.5:
        click.echo("warning: the board covered under half of the image; the distortion near the edges is guessed. "
                   "Add views with the board near the corners.", err=True)
    click.echo(f"fx {k[0, 0]:.2f}  fy {k[1, 1]:.2f}  cx {k[0, 2]:.2f}  cy {k[1, 2]:.2f}  distortion "
               + " ".join(f"{v:+.5f}" for v in cal.distortion))
    click.echo(f"wrote {out_path}")


def _collect_live_views(camera_spec: str, spec, views: int, interval_s: float = 0.7, timeout_s: float = 180.0):
    import cv2

    from ..calibration import BoardFinder
    from ..sensors.frames import VideoCaptureSource

    finder = BoardFinder(spec)
    src = VideoCaptureSource(camera_spec)
    src.start()
    kept, seq, last, t0 = [], 0, 0.0, time.monotonic()
    try:
        while len(kept) < views and time.monotonic() - t0 < timeout_s:
            frame = src.wait_newer(seq, 1.0)
            if frame is None:
                continue
            seq = frame.seq
            if frame.timestamp - last < interval_s:
                continue
            gray = cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY)
            if finder.find(gray) is not None:
                kept.append(gray)
                last = frame.timestamp
                click.echo(f"view {len(kept)}/{views}: move the board to a new place and angle", err=True)
    finally:
        src.stop()
    return kept


@click.command("make-board")
@board_options
@click.option("--out", "out_stem", default="calibration-board", show_default=True, help="output path without suffix")
def make_board(board, squares, square_mm, marker_mm, dictionary, out_stem):
    """Write a printable calibration board (PNG and PDF, true scale)."""
    from pathlib import Path

    from ..printing import write_sheet

    spec = _board_spec(board, squares, square_mm, marker_mm, dictionary)
    writable_output(out_stem, "--out")
    img = spec.draw(px_per_m=300 / 0.0254)
    caption = (f"{board} {spec.squares_x}x{spec.squares_y}, squares {square_mm:g} mm"
               + (f", markers {marker_mm:g} mm, {dictionary}" if board == "charuco" else ""))
    for p in write_sheet(img, spec.size_m, Path(out_stem), caption):
        click.echo(f"wrote {p}")


@click.command("make-pad")
@click.option("--mission", "mission_path", default="missions/demo.yaml", show_default=True, type=click.Path(dir_okay=False))
@click.option("--out", "out_stem", default="pad", show_default=True, help="output path without suffix")
@click.option("--dpi", default=150, show_default=True, type=click.IntRange(20, 600), help="resolution of the PNG and the PDF")
def make_pad(mission_path, out_stem, dpi):
    """Write the mission's pad as a printable sheet (PNG and PDF, true scale)."""
    from pathlib import Path

    from ..pads import SMALL_HALF_SIDE, ArucoPadGeometry, pad_geometry_of
    from ..printing import write_sheet

    writable_output(out_stem, "--out")
    loaded = load_mission(mission_path)
    pad = pad_geometry_of(loaded.mission.pad)
    side_px = pad.size_m * dpi / 0.0254
    if side_px > MAX_SHEET_PIXELS:
        raise click.BadParameter(f"{dpi}: a {pad.size_m:g} m pad at {dpi} dpi is {side_px:.0f} px a side, more than "
                                 f"{MAX_SHEET_PIXELS}; lower --dpi", param_hint="--dpi")
    img = pad.draw(px_per_m=dpi / 0.0254)
    if isinstance(pad, ArucoPadGeometry):
        markers = ", ".join(f"id {m.id}: {m.size_m * 1000:.0f} mm at ({m.x_m * 1000:+.0f}, {m.y_m * 1000:+.0f}) mm"
                            for m in pad.markers)
        caption = f"ArUco pad {pad.size_m * 1000:.0f} mm, {pad.dictionary_name}; top edge = pad heading; {markers}"
    else:
        centres = ", ".join(f"({x * 1000:+.0f}, {y * 1000:+.0f})" for x, y in pad.marker_centres_m)
        caption = (f"Pattern pad {pad.size_m * 1000:.0f} mm, outer ring {pad.pad_ring_radius_m * 2000:.0f} mm; "
                   f"small patterns {SMALL_HALF_SIDE * 2 * pad.size_m * 1000:.0f} mm at {centres} mm "
                   f"(x to the top edge = heading, y right); landing point = centre")
    for p in write_sheet(img, (pad.size_m, pad.size_m), Path(out_stem), caption):
        click.echo(f"wrote {p}")


@click.command()
@click.option("--out", type=click.Path(dir_okay=False), default=None, help="write here instead of printing")
def reference(out):
    """Print (or write) the configuration reference, generated from the schema."""
    from ..reference import reference_markdown

    writable_output(out, "--out")
    text = reference_markdown()
    if out:
        from pathlib import Path

        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text)
        click.echo(f"wrote {out}")
    else:
        click.echo(text, nl=False)


# the verbs this module adds to `companion` (companion/cli/__init__.py)
COMMANDS = (calibrate, make_board, make_pad, reference)
