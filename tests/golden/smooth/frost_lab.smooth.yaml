covplan: 0.1.0
plan: plan
parameters: {speed: 0.5, accel: 1.0, yaw_rate: 1.0, rate: 200.0, thin: 0.03}
duration: 4.31
agents:
- name: neo1
  start: 0.0
  delay: 0.0
  duration: 3.94
  path_length: 1.6863
  waypoints: 54
  hold: false
  max_speed: 0.499653
  max_acceleration: 0.983862
  max_yaw_rate: 0.999999
  max_deviation: 0.00151591
  final:
    position: [-0.106659, -1.368228, 0.809474]
    yaw: 1.49340511
    pitch: 0.0
- name: neo2
  start: 0.0
  delay: 0.0
  duration: 4.31
  path_length: 1.86573
  waypoints: 60
  hold: false
  max_speed: 0.499625
  max_acceleration: 0.963476
  max_yaw_rate: 0.999999
  max_deviation: 0.00168341
  final:
    position: [0.077879, 1.369205, 0.809278]
    yaw: -1.62231912
    pitch: 0.0
separation:
  min: 2.45027
  pair: [neo1, neo2]
  t: 2.575
  rho: 0.5
  required: 0.5
resolutions: []
