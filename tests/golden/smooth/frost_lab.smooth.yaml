covplan: 0.1.0
plan: plan
parameters: {speed: 0.5, accel: 1.0, yaw_rate: 1.0, rate: 200.0, thin: 0.03}
duration: 4.305
agents:
- name: neo1
  start: 0.0
  delay: 0.0
  duration: 3.95
  path_length: 1.68772
  waypoints: 54
  hold: false
  max_speed: 0.5
  max_acceleration: 0.969947
  max_yaw_rate: 0.9199
  max_deviation: 0.00938228
  final:
    position: [-0.106589, -1.368227, 0.80577]
    yaw: 1.49347291
    pitch: 0.00331400607
- name: neo2
  start: 0.0
  delay: 0.0
  duration: 4.305
  path_length: 1.8656
  waypoints: 60
  hold: false
  max_speed: 0.499999
  max_acceleration: 0.962303
  max_yaw_rate: 0.926797
  max_deviation: 0.00167831
  final:
    position: [0.077863, 1.369206, 0.80918]
    yaw: -1.62230409
    pitch: 0.000102
separation:
  min: 2.44937
  pair: [neo1, neo2]
  t: 2.57
  rho: 0.5
  required: 0.5
resolutions: []
