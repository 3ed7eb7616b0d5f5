# yaml-language-server: $schema=../covplan/mission/mission.schema.json
# Sec. VIII of the paper: two drones in the FROST lab around a 0.165 m x 1 m cylinder.
# Landmarks kept between 0.5 m and 1.1 m height (ground effect, ceiling). The paper starts
# both agents at one point; here they start apart.
name: frost-lab
structure:
  path: ../examples/cylinder.ply
  voxel: 0.03
  k: 10
  crop: {z_min: 0.5, z_max: 1.1}
footprint: {D: 1.3, alpha: 0.515, beta: 0.485, gamma: 0.5}
collision: {rho: 0.5, structure: true}
# Sec. VIII: the NEO's monocular camera is fixed on the front of its case and the flights
# tracked position, velocity and yaw only: a level camera that turns with the body.
camera: {pitch: 0}
agents:
  - {name: neo1, position: [-1.7, -1.5, 0.6], direction: [1, 0, 0]}
  - {name: neo2, position: [-1.7, 1.5, 0.8], direction: [1, 0, 0]}
planner:
  duration: 60.0
  dt: 0.01
  max_speed: 0.5
  max_turn_rate: 1.0
  bounds: {min: [-3.0, -3.0, 0.3], max: [3.0, 3.0, 2.5]}
  exchange: {speed_below: 0.05, min_interval: 1.0}
smooth: {speed: 0.5, accel: 1.0, yaw_rate: 1.0, rate: 200}
fly:
  vehicles:
    neo1: {connection: "udpin:127.0.0.1:14550"}
    neo2: {connection: "udpin:127.0.0.1:14551"}
