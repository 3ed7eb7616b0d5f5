covplan: 0.1.0
plan: plan
parameters: {speed: 0.5, accel: 1.0, yaw_rate: 1.0, rate: 200.0, thin: 0.03}
duration: 11.805
agents:
- name: uav1
  start: 0.0
  delay: 0.0
  duration: 5.725
  path_length: 2.1538
  waypoints: 73
  hold: false
  max_speed: 0.469392
  max_acceleration: 0.926546
  max_yaw_rate: 0.935591
  max_deviation: 0.00964242
  final:
    position: [-0.97339, -2.704501, 0.5]
    yaw: 1.22933892
    pitch: 0.146718822
- name: uav2
  start: 0.0
  delay: 0.0
  duration: 4.95
  path_length: 1.69623
  waypoints: 56
  hold: false
  max_speed: 0.489722
  max_acceleration: 0.990185
  max_yaw_rate: 0.979512
  max_deviation: 0.0165496
  final:
    position: [-2.215482, 2.274411, 0.931502]
    yaw: -0.798106769
    pitch: 0.0282867721
- name: uav3
  start: 0.0
  delay: 0.0
  duration: 7.165
  path_length: 2.3225
  waypoints: 79
  hold: false
  max_speed: 0.409828
  max_acceleration: 0.961691
  max_yaw_rate: 0.819655
  max_deviation: 0.00778781
  final:
    position: [2.713731, 0.626069, 0.5]
    yaw: 3.3656352
    pitch: 0.141319921
- name: uav4
  start: 0.0
  delay: 0.0
  duration: 11.805
  path_length: 4.7167
  waypoints: 152
  hold: false
  max_speed: 0.49129
  max_acceleration: 0.992368
  max_yaw_rate: 0.97865
  max_deviation: 0.0159142
  final:
    position: [0.033829, -0.008151, 4.844713]
    yaw: 2.25579241
    pitch: -1.56938211
separation:
  min: 3.01788
  pair: [uav1, uav2]
  t: 0.495
  rho: 0.5
  required: 0.5
resolutions: []
