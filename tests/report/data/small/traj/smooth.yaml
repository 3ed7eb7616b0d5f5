covplan: 0.1.0
plan: plan
parameters: {speed: 0.5, accel: 1.0, yaw_rate: 1.0, rate: 20.0, thin: 0.03}
duration: 2.8
agents:
- name: uav1
  start: 0.0
  delay: 0.0
  duration: 2.8
  path_length: 0.872274
  waypoints: 29
  hold: false
  max_speed: 0.499999
  max_acceleration: 0.986783
  max_yaw_rate: 0.900257
  max_deviation: 0.0123562
  final:
    position: [-1.801318, -1.800203, 1.144886]
    yaw: 0.785456907
    pitch: -0.0428621229
- name: uav2
  start: 0.0
  delay: 0.0
  duration: 2.6
  path_length: 0.811997
  waypoints: 27
  hold: false
  max_speed: 0.490326
  max_acceleration: 0.96094
  max_yaw_rate: 0.913453
  max_deviation: 0.0129792
  final:
    position: [1.846526, 1.842633, 1.5452]
    yaw: 3.92586838
    pitch: -0.175430453
separation:
  min: 4.26146
  pair: [uav1, uav2]
  t: 0.0
  rho: 0.5
  required: 0.495
  tolerance: 0.01
sync:
  setting: auto
  agents: []
resolutions: []
plan_certificate:
  passed: true
  failed: []
