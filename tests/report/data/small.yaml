# A small result for the report's browser test (tests/report/test_browser.py): paper_sim's
# cylinder, coarse, two agents, a short plan. tests/report/data/make_small.py plans and
# smooths it and writes a synthetic flight beside it; the folders are committed.
name: report-small
structure: {path: ../../../examples/sim_cylinder.ply, voxel: 0.3, k: 10}
footprint: {D: 2.5, alpha: 0.515, beta: 0.485, gamma: 1.0}
collision: {rho: 0.5, structure: false}
camera: {}
agents:
  - {name: uav1, position: [-1.5, -1.5, 0.8], direction: [1, 0, 0]}
  - {name: uav2, position: [1.5, 1.5, 1.2], direction: [-1, 0, 0]}
planner:
  duration: 20.0
  dt: 0.02
  max_speed: 0.5
  max_turn_rate: 1.0
  seed: 0
  bounds: {min: [-10.0, -10.0, 0.5], max: [10.0, 10.0, 10.0]}
smooth: {speed: 0.5, accel: 1.0, yaw_rate: 1.0, rate: 20}
