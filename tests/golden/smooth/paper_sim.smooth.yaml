covplan: 0.1.0
plan: plan
parameters: {speed: 0.5, accel: 1.0, yaw_rate: 1.0, rate: 200.0, thin: 0.03}
duration: 11.74
agents:
- name: uav1
  start: 0.0
  delay: 0.0
  duration: 5.42
  path_length: 2.15615
  waypoints: 73
  hold: false
  max_speed: 0.492099
  max_acceleration: 0.99558
  max_yaw_rate: 0.980228
  max_deviation: 0.00960431
  final:
    position: [-0.969768, -2.698732, 0.5]
    yaw: 1.22925112
    pitch: 0.145691865
- name: uav2
  start: 0.0
  delay: 0.0
  duration: 5.005
  path_length: 1.70715
  waypoints: 57
  hold: false
  max_speed: 0.487671
  max_acceleration: 0.947198
  max_yaw_rate: 0.975363
  max_deviation: 0.0166719
  final:
    position: [-2.215479, 2.274412, 0.931507]
    yaw: -0.798108183
    pitch: 0.0282847713
- name: uav3
  start: 0.0
  delay: 0.0
  duration: 9.205
  path_length: 2.31712
  waypoints: 79
  hold: false
  max_speed: 0.317216
  max_acceleration: 0.97371
  max_yaw_rate: 0.634429
  max_deviation: 0.00515357
  final:
    position: [2.718831, 0.628753, 0.5]
    yaw: 3.3655588
    pitch: 0.142283594
- name: uav4
  start: 0.0
  delay: 0.0
  duration: 11.74
  path_length: 4.71487
  waypoints: 152
  hold: false
  max_speed: 0.494659
  max_acceleration: 0.999512
  max_yaw_rate: 0.985409
  max_deviation: 0.0141063
  final:
    position: [0.033816, -0.00789, 4.843761]
    yaw: 2.24610956
    pitch: -1.56938211
separation:
  min: 3.0169
  pair: [uav1, uav2]
  t: 0.49
  rho: 0.5
  required: 0.5
resolutions: []
