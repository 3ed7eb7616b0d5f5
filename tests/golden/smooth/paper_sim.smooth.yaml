covplan: 0.1.0
plan: plan
parameters: {speed: 0.5, accel: 1.0, yaw_rate: 1.0, rate: 200.0, thin: 0.03}
duration: 11.945
agents:
- name: uav1
  start: 0.0
  delay: 0.0
  duration: 6.315
  path_length: 2.72982
  waypoints: 89
  hold: false
  max_speed: 0.496922
  max_acceleration: 0.988031
  max_yaw_rate: 0.977085
  max_deviation: 0.014052
  final:
    position: [-1.041072, -2.964531, 0.912338]
    yaw: 1.23270914
    pitch: 0.0321325292
- name: uav2
  start: 0.0
  delay: 0.0
  duration: 5.625
  path_length: 1.90609
  waypoints: 63
  hold: false
  max_speed: 0.47954
  max_acceleration: 0.977057
  max_yaw_rate: 0.959098
  max_deviation: 0.011719
  final:
    position: [-2.219629, 2.262063, 0.907018]
    yaw: -0.794679838
    pitch: 0.0350952039
- name: uav3
  start: 0.0
  delay: 0.0
  duration: 6.98
  path_length: 2.99977
  waypoints: 98
  hold: false
  max_speed: 0.498396
  max_acceleration: 0.994548
  max_yaw_rate: 0.97883
  max_deviation: 0.0165985
  final:
    position: [2.979434, 0.677333, 0.888893]
    yaw: 3.36561581
    pitch: 0.0377139397
- name: uav4
  start: 0.0
  delay: 0.0
  duration: 11.945
  path_length: 4.7129
  waypoints: 152
  hold: false
  max_speed: 0.492519
  max_acceleration: 0.998268
  max_yaw_rate: 0.981268
  max_deviation: 0.013908
  final:
    position: [0.033943, -0.008259, 4.842807]
    yaw: 2.33128988
    pitch: -1.56938211
separation:
  min: 3.0287
  pair: [uav1, uav2]
  t: 0.43
  rho: 0.5
  required: 0.5
resolutions: []
