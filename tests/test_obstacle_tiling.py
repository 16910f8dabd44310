"""Bringing an aerial obstacle model: VisDrone's labels mapped to the safety classes by
configuration alone, and tiled full-resolution inference that finds what the shrunk frame loses.

The model here is generated: a yolov8-layout "detector" with VisDrone-DET's ten labels that
reports a pedestrian in every 8 px cell of its input whose mean brightness is high. Averaged
over the cell, a person-sized blob scores only at its native scale: shrunk with the whole frame
to the network's input, it is lost, as small people are lost by a real detector.
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
import yaml
from onnx import TensorProto, helper, numpy_helper

from companion.config import VISDRONE_LABEL_MAP, load_mission
from companion.daemon import make_obstacle_detector
from companion.errors import ConfigError
from companion.perception.onnx_models import Detection
from companion.perception.tiling import TiledDetector, merge_detections, tile_origins

VISDRONE = ["pedestrian", "people", "bicycle", "car", "van", "truck", "tricycle", "awning-tricycle", "bus", "motor"]
SIZE, CELL = 320, 8
REPO_MISSION = "missions/demo.yaml"


def brightness_model(path):
    """[1, 3, 320, 320] RGB 0..1 -> [1, 14, 1600]: per 8 px cell a box of the cell and a
    pedestrian score sigmoid(20 (mean - 0.5)); the other nine classes score 0."""
    n = (SIZE // CELL) ** 2
    rows, cols = np.divmod(np.arange(n), SIZE // CELL)
    boxes = np.stack([(cols + 0.5) * CELL, (rows + 0.5) * CELL, np.full(n, CELL), np.full(n, CELL)])[None]
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["grey"], axes=[1], keepdims=1),
        helper.make_node("AveragePool", ["grey"], ["cells"], kernel_shape=[CELL, CELL], strides=[CELL, CELL]),
        helper.make_node("Sub", ["cells", "half"], ["centred"]),
        helper.make_node("Mul", ["centred", "gain"], ["logit"]),
        helper.make_node("Sigmoid", ["logit"], ["score"]),
        helper.make_node("Reshape", ["score", "flat"], ["pedestrian"]),
        helper.make_node("Mul", ["pedestrian", "zero"], ["z"]),
        helper.make_node("Tile", ["z", "nine"], ["others"]),
        helper.make_node("Concat", ["boxes", "pedestrian", "others"], ["output0"], axis=1),
    ]
    inits = [numpy_helper.from_array(np.array(0.5, np.float32), "half"),
             numpy_helper.from_array(np.array(20.0, np.float32), "gain"),
             numpy_helper.from_array(np.array(0.0, np.float32), "zero"),
             numpy_helper.from_array(np.array([1, 1, n], np.int64), "flat"),
             numpy_helper.from_array(np.array([1, 9, 1], np.int64), "nine"),
             numpy_helper.from_array(boxes.astype(np.float32), "boxes")]
    graph = helper.make_graph(nodes, "brightness", [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, SIZE, SIZE])],
                              [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, 14, n])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


@pytest.fixture
def visdrone_mission(tmp_path):
    brightness_model(tmp_path / "visdrone-yolov8.onnx")
    (tmp_path / "visdrone.txt").write_text("\n".join(VISDRONE) + "\n")

    def write(**obstacles):
        mission = yaml.safe_load(open(REPO_MISSION))
        mission.setdefault("safety", {})["enabled"] = True
        mission["safety"]["obstacles"] = {"source": "model", "model": "visdrone-yolov8.onnx", "labels": "visdrone.txt",
                                          "format": "yolov8", "input_size": SIZE, **obstacles}
        for key in ("pad", "vehicle", "camera"):  # the demo mission's files, named from the tmp folder
            if isinstance(mission.get(key), str):
                mission[key] = str((Path(REPO_MISSION).parent / mission[key]).resolve())
        path = tmp_path / "visdrone.yaml"
        path.write_text(yaml.safe_dump(mission))
        return path
    return write


def frame_with_person(x, y, size=16):
    img = np.zeros((720, 1280, 3), np.uint8)
    img[y:y + size, x:x + size] = 255
    return img


def test_a_visdrone_model_runs_by_configuration_alone_and_reports_people(visdrone_mission):
    det = make_obstacle_detector(load_mission(visdrone_mission(label_map="visdrone")))
    found = det.detect(frame_with_person(600, 300, size=160))  # large: found at the shrunk scale too
    assert found and {d.label for d in found} == {"person"}
    assert VISDRONE_LABEL_MAP["van"] == "car" and set(VISDRONE_LABEL_MAP) == set(VISDRONE)


def test_tiles_find_a_small_person_that_the_shrunk_frame_loses(visdrone_mission):
    whole = make_obstacle_detector(load_mission(visdrone_mission(label_map="visdrone")))
    tiled = make_obstacle_detector(load_mission(visdrone_mission(label_map="visdrone", tiles={"enabled": True})))
    assert isinstance(tiled, TiledDetector) and len(tiled.tiles(1280, 720)) == 15
    person = frame_with_person(613, 309)  # 16 px: 4 px at the whole frame's 320 px input
    assert whole.detect(person) == []
    found = tiled.detect(person)
    assert found and all(d.label == "person" for d in found)
    for d in found:  # every box on the person
        x1, y1, x2, y2 = d.box
        assert 613 - CELL <= x1 and x2 <= 613 + 16 + CELL and 309 - CELL <= y1 and y2 <= 309 + 16 + CELL
    assert tiled.detect(np.zeros((720, 1280, 3), np.uint8)) == []


def test_tiles_cover_the_frame_and_overlap():
    for length, tile, overlap in ((1280, 320, 48), (720, 320, 48), (640, 640, 48), (1000, 320, 0)):
        starts = tile_origins(length, tile, overlap)
        assert starts[0] == 0 and min(starts[-1] + tile, length) == length
        assert all(b - a <= tile - overlap for a, b in zip(starts, starts[1:]))


def test_an_object_cut_by_a_tile_edge_is_one_object():
    """Seen whole in one tile and cut by the next tile's edge (with the better score there): one
    box, the union. Two people side by side, and a car over a person, stay apart."""
    found = [Detection((130, 100, 160, 180), 0.8, 0, "person"), Detection((100, 100, 160, 180), 0.6, 0, "person"),
             Detection((200, 100, 230, 180), 0.7, 0, "person"), Detection((228, 100, 258, 180), 0.7, 0, "person"),
             Detection((100, 100, 160, 180), 0.7, 3, "car")]
    merged = merge_detections(found)
    assert sorted(d.box for d in merged if d.label == "person") == [(100, 100, 160, 180), (200, 100, 230, 180),
                                                                    (228, 100, 258, 180)]
    assert max(d.score for d in merged if d.box == (100, 100, 160, 180) and d.label == "person") == 0.8
    assert [d.label for d in merged].count("car") == 1


def test_a_label_map_naming_a_label_the_model_lacks_is_refused(visdrone_mission):
    with pytest.raises(ConfigError, match="label_map.*pedestrain"):
        make_obstacle_detector(load_mission(visdrone_mission(label_map={"pedestrain": "person"})))
    with pytest.raises(ConfigError, match="label_map.*no 'person' label"):
        make_obstacle_detector(load_mission(visdrone_mission()))  # its pedestrians would pass unseen
    with pytest.raises(ConfigError, match="classes.*'dog'.*not a class of the model"):
        make_obstacle_detector(load_mission(visdrone_mission(classes=["dog"])))
    with pytest.raises(ConfigError, match="overlap_px"):
        make_obstacle_detector(load_mission(visdrone_mission(label_map="visdrone", tiles={"enabled": True, "overlap_px": 200})))


def test_a_bad_label_map_is_one_line_and_exit_2_from_the_cli(visdrone_mission):
    path = visdrone_mission(label_map={"pedestrain": "person"})
    out = subprocess.run([sys.executable, "-m", "companion", "sim", "--mission", str(path), "--scenario", "calm"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "safety.obstacles.label_map" in lines[0] and "Traceback" not in out.stderr
