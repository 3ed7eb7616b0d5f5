# yaml-language-server: $schema=../covplan/mission/mission.schema.json
# missions/u_building.yaml with the camera footprint: plans whose optimum is a usable photograph
# (in the 90-degree view, in the band [2.5, 7.5] m, facing). Six drones listed; `covplan sweep`
# sizes the fleet on ring starts. A U-shaped building round a courtyard (24 x 18 m, 10 m tall),
# kept off the walls and above 2 m.
name: u-building-camera
structure:
  path: ../examples/u_building.obj
  voxel: 0.5
  k: 10
footprint: {model: camera, D: 5.0}   # the camera footprint of the camera below (README: model notes)
collision: {rho: 1.0, structure: true}
camera: {pitch: [-90, 30], fov_deg: 90}   # the gimbal of u_building; the audit's 90-degree view
agents:
  - {name: a1, position: [-20.0, -15.0, 3.0], direction: [1, 1, 0]}
  - {name: a2, position: [0.0, -16.0, 5.0], direction: [0, 1, 0]}
  - {name: a3, position: [20.0, -15.0, 3.0], direction: [-1, 1, 0]}
  - {name: a4, position: [20.0, 15.0, 6.0], direction: [-1, -1, 0]}
  - {name: a5, position: [0.0, 16.0, 12.0], direction: [0, -1, -0.3]}
  - {name: a6, position: [-20.0, 15.0, 6.0], direction: [1, -1, 0]}
planner:
  duration: 600.0   # the sweep records every step: 30000 steps x 32 agents stay within budget
  dt: 0.02
  max_speed: 2.0
  max_turn_rate: 1.0
  gain_v: 1.0
  bounds: {min: [-40, -40, 2.0], max: [40, 40, 30]}
  # an exchange moves a landmark for a gain above 1 % of a well-seen landmark's D^2 = 25
  exchange: {speed_below: 0.1, min_interval: 2.0, max_interval: 10.0, partner: border, min_gain: 0.25}
smooth: {speed: 2.0, accel: 1.0, yaw_rate: 0.5, rate: 200}
