"""Printable sheets at true scale: the pad and the calibration board, as PNG and PDF."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

MARGIN_M = 0.02
CAPTION_M = 0.03
INCH_M = 0.0254


def write_sheet(image: np.ndarray, size_m: tuple[float, float], out_stem: Path, caption: str) -> list[Path]:
    """Write out_stem.png (with its DPI set for true scale) and out_stem.pdf (page = pattern + margins)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_stem.parent.mkdir(parents=True, exist_ok=True)
    w_m, h_m = size_m
    dpi = image.shape[1] / (w_m / INCH_M)
    png = out_stem.with_suffix(".png")
    # Pillow, not plt.imsave: a 1 m pad at 150 dpi is 35 Mpx, and a colormap over it took seconds
    Image.fromarray(image).save(png, dpi=(dpi, dpi))
    page_w, page_h = w_m + 2 * MARGIN_M, h_m + 2 * MARGIN_M + CAPTION_M
    fig = plt.figure(figsize=(page_w / INCH_M, page_h / INCH_M))
    ax = fig.add_axes([MARGIN_M / page_w, (MARGIN_M + CAPTION_M) / page_h, w_m / page_w, h_m / page_h])
    # "none": the pattern goes into the PDF as its own pixels, not resampled to a page-sized raster;
    # RGB bytes, so that matplotlib has no colormap to run over them
    ax.imshow(np.dstack([image] * 3) if image.ndim == 2 else image, interpolation="none")
    ax.set_axis_off()
    fig.text(MARGIN_M / page_w, MARGIN_M / page_h, caption + "  —  print at 100 % (no scaling); check the dimensions",
             fontsize=9, va="bottom")
    pdf = out_stem.with_suffix(".pdf")
    fig.savefig(pdf)
    plt.close(fig)
    return [png, pdf]
