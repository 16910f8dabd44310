# The simulator's downward camera (1280x720, ~70 deg horizontal field of view).
# A real camera's file is written by `companion calibrate`.
model: pinhole
image_size: [1280, 720]
camera_matrix:
  - [914.0, 0.0, 640.0]
  - [0.0, 914.0, 360.0]
  - [0.0, 0.0, 1.0]
distortion: [-0.06, 0.012, 0.0, 0.0, 0.0]
rms_reprojection_error_px: null
