"""Where the shipped files are: the models, the example missions and configuration, the scenarios.

In a checkout (and an editable install) they are the repository's own folders: `models/`,
`missions/`, `config/`, `sitl/scenarios/`. A wheel carries copies of them, in the same layout, as
package data under `companion/_assets/` (see setup.py), so that a plain `pip install .` finds them
from any directory. The layout is the same in both, so the paths the files give to each other
(a mission's `../config/vehicle_quad.yaml`, a scenario's `../../config/observer_sim.yaml`) hold.

`COMPANION_ASSETS` names another folder of that layout (e.g. a model folder kept outside the
installation); the shipped one is the default.
"""

from __future__ import annotations

import os
from pathlib import Path

PACKAGED = Path(__file__).resolve().parent / "_assets"
CHECKOUT = Path(__file__).resolve().parents[1]


def root() -> Path:
    """The folder that holds models/, missions/, config/ and sitl/scenarios/."""
    configured = os.environ.get("COMPANION_ASSETS")
    if configured:
        return Path(configured)
    return PACKAGED if (PACKAGED / "models").is_dir() else CHECKOUT


def models() -> Path:
    return root() / "models"


def scenarios() -> Path:
    return root() / "sitl" / "scenarios"


def locate(path: str | Path) -> Path:
    """A file the user named: as given when it exists (or is absolute); otherwise, for a relative
    path such as `missions/demo.yaml`, the shipped file of that name if there is one."""
    path = Path(path)
    if path.is_absolute() or path.exists():
        return path
    shipped = root() / path
    return shipped if shipped.is_file() else path


def sample_photo(name: str):
    """One of scikit-image's sample photographs (`skimage.data`, the `sim` extra) as 8-bit BGR:
    the pixels cv2.imread(..., IMREAD_COLOR) gives for its file, except `horse`, whose
    skimage.data function gives the silhouette thresholded (no anti-aliased edge)."""
    import cv2
    import numpy as np
    import skimage.data

    loaders = {"motorcycle_left": lambda: skimage.data.stereo_motorcycle()[0], "color": skimage.data.colorwheel}
    img = (loaders.get(name) or getattr(skimage.data, name))()
    if img.dtype == bool:
        img = np.where(img, 255, 0).astype(np.uint8)
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    return cv2.cvtColor(img, cv2.COLOR_RGBA2BGR if img.shape[2] == 4 else cv2.COLOR_RGB2BGR)
