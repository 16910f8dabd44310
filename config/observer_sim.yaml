# A ground observer node by the pad (`companion observe --config config/observer_sim.yaml`).
# In `companion sim`, a scenario's ground_node places it and wires its output; on a real node,
# set the surveyed position, the camera (`source`) and where the reports go.
name: pad-node
camera: camera_ground.yaml
source: "0"
position:
  latitude_deg: 47.397742
  longitude_deg: 8.545594
  altitude_amsl_m: 488.3
pointing:
  elevation_deg: 90.0
  azimuth_deg: 180.0        # image top towards north
drone_width_m: 0.56         # rotor tip to rotor tip of the drones flying here
detector:
  model: ../models/drone/drone-ghost.onnx
  format: yolox
  input_size: 800
  score_threshold: 0.5
  rate_hz: 10
tracking:
  confirm_detections: 3
  lost_after_s: 2.0
output:
  urls: ["udpout:127.0.0.1:14550"]   # QGroundControl's default port
  system_id: 42
  rate_hz: 2
