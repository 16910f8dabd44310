# The ground observer node's upward camera in the simulator (1280x960, 60 deg horizontal field
# of view, a mild barrel lens). A real node's file is written by `companion calibrate`.
model: pinhole
image_size: [1280, 960]
camera_matrix:
  - [1108.5, 0.0, 640.0]
  - [0.0, 1108.5, 480.0]
  - [0.0, 0.0, 1.0]
distortion: [-0.05, 0.01, 0.0, 0.0, 0.0]
rms_reprojection_error_px: null
