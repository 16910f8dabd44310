"""The pattern-pad detector's training side, kept apart as YOLOX keeps it:

- `synthetic`: copy-paste scenes of the pattern pad and their COCO labels (no torch);
- `network`: the A-YOLOX-style network (torch, the optional `train` extra);
- `trainer`: the training loop and the ONNX export;
- `evaluation`: COCO metrics of an ONNX model on a rendered test set (no torch);
- `experiment`: the settings of one training run, in one place.
"""
