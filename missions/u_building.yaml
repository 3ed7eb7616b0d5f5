# yaml-language-server: $schema=../covplan/mission/mission.schema.json
# A U-shaped building round a courtyard (24 x 18 m, 10 m tall): six drones, a 5 m stand-off,
# kept off the walls and above 2 m.
name: u-building
structure:
  path: ../examples/u_building.obj
  voxel: 0.5
  k: 10
footprint: {D: 5.0, alpha: 0.515, beta: 0.485, gamma: 1.0}
collision: {rho: 1.0, structure: true}
camera: {pitch: [-90, 30]}   # a typical gimbal: straight down to 30 degrees up
agents:
  - {name: a1, position: [-20.0, -15.0, 3.0], direction: [1, 1, 0]}
  - {name: a2, position: [0.0, -16.0, 5.0], direction: [0, 1, 0]}
  - {name: a3, position: [20.0, -15.0, 3.0], direction: [-1, 1, 0]}
  - {name: a4, position: [20.0, 15.0, 6.0], direction: [-1, -1, 0]}
  - {name: a5, position: [0.0, 16.0, 12.0], direction: [0, -1, -0.3]}
  - {name: a6, position: [-20.0, 15.0, 6.0], direction: [1, -1, 0]}
planner:
  duration: 600.0   # converges at t = 399 s since the ground face is dropped: keep a margin
  dt: 0.02
  max_speed: 2.0
  max_turn_rate: 1.0
  gain_v: 1.0
  bounds: {min: [-40, -40, 2.0], max: [40, 40, 30]}
  exchange: {speed_below: 0.1, min_interval: 2.0, max_interval: 10.0, partner: round-robin}
smooth: {speed: 2.0, accel: 1.0, yaw_rate: 0.5, rate: 200}
