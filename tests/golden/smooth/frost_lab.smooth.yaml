covplan: 0.1.0
plan: plan
parameters: {speed: 0.5, accel: 1.0, yaw_rate: 1.0, rate: 200.0, thin: 0.03}
duration: 4.3
agents:
- name: neo1
  start: 0.0
  delay: 0.0
  duration: 3.935
  path_length: 1.68427
  waypoints: 54
  hold: false
  max_speed: 0.5
  max_acceleration: 0.969579
  max_yaw_rate: 0.9199
  max_deviation: 0.00549275
  final:
    position: [-0.109351, -1.368002, 0.805425]
    yaw: 1.4907915
    pitch: 0.00362300793
- name: neo2
  start: 0.0
  delay: 0.0
  duration: 4.3
  path_length: 1.86534
  waypoints: 60
  hold: false
  max_speed: 0.499999
  max_acceleration: 0.962304
  max_yaw_rate: 0.926797
  max_deviation: 0.00160786
  final:
    position: [0.077732, 1.369212, 0.809146]
    yaw: -1.62217695
    pitch: 0.000132
separation:
  min: 2.44937
  pair: [neo1, neo2]
  t: 2.57
  rho: 0.5
  required: 0.5
resolutions: []
