"""`companion make-pad`: printable sheets at true scale, for both pad types."""

import re

import cv2
import pytest
from click.testing import CliRunner

from companion.cli import main

from .conftest import REPO


@pytest.mark.parametrize(("mission", "side_m"), [("demo.yaml", 1.2), ("pattern.yaml", 1.0)])
def test_make_pad_writes_a_true_scale_sheet(tmp_path, mission, side_m):
    out = tmp_path / "pad"
    result = CliRunner().invoke(main, ["make-pad", "--mission", str(REPO / "missions" / mission), "--out", str(out), "--dpi", "50"])
    assert result.exit_code == 0, result.output
    pdf = out.with_suffix(".pdf").read_bytes()
    # The PDF page is the pad plus 2 cm margins across (72 points per inch), and it embeds the
    # pattern as its own pixels, not resampled.
    page_w_pt = float(re.search(rb"/MediaBox \[ 0 0 ([0-9.]+) ", pdf).group(1))
    assert abs(page_w_pt - (side_m + 2 * 0.02) / 0.0254 * 72) < 0.5
    assert int(re.search(rb"/Subtype /Image /Width (\d+)", pdf).group(1)) == round(side_m / 0.0254 * 50)
    png = out.with_suffix(".png")
    img = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    # 50 dots per inch here (150 by default): the PNG is the pad itself, side_m across.
    assert abs(img.shape[1] - side_m / 0.0254 * 50) <= 1
    # The PNG carries its resolution, so that it prints at true scale.
    from PIL import Image

    dpi = Image.open(png).info["dpi"]
    assert abs(dpi[0] - 50) < 0.5
    assert img.min() < 30 and img.max() > 225  # black print on white
