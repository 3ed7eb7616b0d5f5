covplan: 0.1.0
plan: plan
parameters: {speed: 0.5, accel: 1.0, yaw_rate: 1.0, rate: 200.0, thin: 0.03}
duration: 4.305
agents:
- name: neo1
  start: 0.0
  delay: 0.0
  duration: 3.93
  path_length: 1.68245
  waypoints: 54
  hold: false
  max_speed: 0.499629
  max_acceleration: 0.983732
  max_yaw_rate: 0.999999
  max_deviation: 0.00251977
  final:
    position: [-0.110403, -1.367921, 0.809473]
    yaw: 1.48977068
    pitch: 0.0
- name: neo2
  start: 0.0
  delay: 0.0
  duration: 4.305
  path_length: 1.86585
  waypoints: 60
  hold: false
  max_speed: 0.499626
  max_acceleration: 0.963487
  max_yaw_rate: 0.999999
  max_deviation: 0.00169391
  final:
    position: [0.077966, 1.369202, 0.809278]
    yaw: -1.62240321
    pitch: 0.0
separation:
  min: 2.45027
  pair: [neo1, neo2]
  t: 2.575
  rho: 0.5
  required: 0.5
resolutions: []
