"""The one gate every file the product is given passes: missions, vehicle, camera, scenario and
observer files, models, label files, flight records and test-set annotations.

A file must be a regular file (a FIFO or a device would block or never end), no larger than its
kind allows, and text files must be UTF-8. Each refusal is one CompanionError naming the file.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from pathlib import Path

from .errors import CompanionError

# Limits per kind of file, far above any real one and far below what would hurt.
MAX_CONFIG_BYTES = 1 << 20  # YAML configuration: the largest shipped is a few kB
MAX_LABEL_BYTES = 1 << 20
MAX_MODEL_BYTES = 1 << 30  # ONNX detectors: the shipped ones are 1-10 MB
MAX_RECORD_BYTES = 2 << 30  # a flight record's log.jsonl
MAX_ANNOTATIONS_BYTES = 1 << 30

Refusal = Callable[[str], CompanionError]
KIND_NAMES = {stat.S_IFDIR: "a directory", stat.S_IFIFO: "a FIFO", stat.S_IFCHR: "a character device",
              stat.S_IFBLK: "a block device", stat.S_IFSOCK: "a socket"}


def checked_file(path: Path, max_bytes: int, refuse: Refusal) -> Path:
    """path, if it is a readable regular file of at most max_bytes; else refuse(problem)."""
    try:
        st = os.stat(path)  # stat, not open: opening a FIFO blocks until a writer comes
    except FileNotFoundError:
        raise refuse("file not found") from None
    except OSError as exc:
        raise refuse(f"cannot read: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise refuse(f"not a regular file ({KIND_NAMES.get(stat.S_IFMT(st.st_mode), 'special file')})")
    if st.st_size > max_bytes:
        raise refuse(f"{st.st_size} bytes, more than the {max_bytes} bytes allowed for this kind of file")
    return path


def read_bytes(path: Path, max_bytes: int, refuse: Refusal) -> bytes:
    checked_file(path, max_bytes, refuse)
    try:
        with open(path, "rb") as f:
            data = f.read(max_bytes + 1)  # it may have grown since the stat
    except OSError as exc:
        raise refuse(f"cannot read: {exc.strerror}") from None
    if len(data) > max_bytes:
        raise refuse(f"more than the {max_bytes} bytes allowed for this kind of file")
    return data


def read_text(path: Path, max_bytes: int, refuse: Refusal) -> str:
    """The file's text, which must be UTF-8 (a UTF-8 byte-order mark is allowed)."""
    data = read_bytes(path, max_bytes, refuse)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise refuse(f"not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); "
                     "save it as UTF-8") from None


def _json_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def read_json(path: Path, max_bytes: int, refuse: Refusal):
    """A JSON file's data; NaN and Infinity (which Python's json reads) are refused."""
    import json

    text = read_text(path, max_bytes, refuse)
    try:
        return json.loads(text, parse_constant=_json_constant)
    except ValueError as exc:
        raise refuse(f"not valid JSON: {exc}") from None


def check_coco_annotations(path: Path):
    """A COCO test set's annotations.json, with the fields the evaluation reads, all well formed."""
    import math

    from .errors import ConfigError

    path = Path(path)
    data = read_json(path, MAX_ANNOTATIONS_BYTES, lambda problem: ConfigError(path, None, problem=problem))
    if not isinstance(data, dict):
        raise ConfigError(path, None, problem="expected a JSON object with images, annotations and categories")
    wanted = {"images": {"id": int, "file_name": str},
              "annotations": {"id": int, "image_id": int, "category_id": int, "bbox": list, "area": (int, float),
                              "iscrowd": int},
              "categories": {"id": int, "name": str}}
    for section, fields in wanted.items():
        items = data.get(section)
        if not isinstance(items, list):
            raise ConfigError(path, section, problem="missing, or not a list", has_value=False)
        for i, item in enumerate(items):
            if not isinstance(item, dict):
                raise ConfigError(path, f"{section}.{i}", item, "not an object")
            for key, kind in fields.items():
                value = item.get(key)
                if not isinstance(value, kind) or isinstance(value, bool):
                    raise ConfigError(path, f"{section}.{i}.{key}", value, "missing or of the wrong type")
            bbox = item.get("bbox")
            if section == "annotations" and (len(bbox) != 4 or not all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in bbox)
                    or bbox[2] < 0 or bbox[3] < 0):
                raise ConfigError(path, f"{section}.{i}.bbox", bbox, "expected [x, y, width, height], finite, sizes >= 0")
    images = {im["id"] for im in data["images"]}
    for i, a in enumerate(data["annotations"]):
        if a["image_id"] not in images:
            raise ConfigError(path, f"annotations.{i}.image_id", a["image_id"], "not the id of an image in this file")
    return data
