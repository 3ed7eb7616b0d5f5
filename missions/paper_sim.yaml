# yaml-language-server: $schema=../covplan/mission/mission.schema.json
# Sec. VII of the paper: 4 simulated camera drones around a cylinder.
# The paper's printed starts repeat one point (coincident agents make the collision term
# infinite), so the four starts here are distinct. They sit at 0.5-1.5 m, not 0-1 m, and a
# keep-in box holds the team above 0.5 m: a plan that is to be flown stays off the ground.
name: paper-sim
structure:
  path: ../examples/sim_cylinder.ply   # r 0.5 m, h 2 m
  voxel: 0.1
  k: 10
landmarks: null
footprint: {D: 2.5, alpha: 0.515, beta: 0.485, gamma: 1.0}
collision: {rho: 0.5, structure: false}   # B_i = the other agents
camera: {}   # no pitch: the view direction is free on the sphere, as in the paper's simulation
agents:
  - {name: uav1, position: [-1.5, -1.5, 0.5], direction: [1, 0, 0]}
  - {name: uav2, position: [-1.5, 1.5, 1.0], direction: [1, 0, 0]}
  - {name: uav3, position: [1.5, 1.5, 0.5], direction: [-1, 0, 0]}
  - {name: uav4, position: [1.5, -1.5, 1.5], direction: [-1, 0, 0]}
planner:
  duration: 100.0
  dt: 0.01
  max_speed: 0.5
  max_turn_rate: 1.0
  seed: 0
  # Not in the paper: the ground. Without it one agent settles below z = 0 to see the
  # cylinder's base; a plan that is to be flown must stay above ground.
  bounds: {min: [-10.0, -10.0, 0.5], max: [10.0, 10.0, 10.0]}
  exchange: {speed_below: 0.05, min_interval: 1.0, max_interval: 5.0, partner: round-robin}
smooth: {speed: 0.5, accel: 1.0, yaw_rate: 1.0, rate: 200}
fly:
  stream_rate: 50
  vehicles:
    uav1: {connection: "udpin:127.0.0.1:14540"}
    uav2: {connection: "udpin:127.0.0.1:14541"}
    uav3: {connection: "udpin:127.0.0.1:14542"}
    uav4: {connection: "udpin:127.0.0.1:14543"}
