"""The detectors' training side (the pattern pad's, the ground observer's drones), kept apart as
YOLOX keeps it:

- `synthetic`: copy-paste scenes of the pattern pad and their COCO labels (no torch);
- `sky`, `drone_synthetic`: upward views of multirotors against the sky, and their labels (no torch);
- `quantize`: INT8 models for the edge (onnx, the `train` extra);
- `network`: the A-YOLOX-style network (torch, the optional `train` extra);
- `trainer`: the training loop, over `data` (the datasets and their augmentation), `losses`
  (SimOTA and YOLOX's loss), `ema`, `checkpoint` (resuming) and `export` (ONNX, provenance);
- `evaluation`: COCO metrics of an ONNX model on a rendered test set (no torch);
- `experiment`: the settings of one training run, in one place.
"""
