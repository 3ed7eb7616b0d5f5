covplan: 0.1.0
mission: {name: frost-lab, file: frost_lab.yaml}
landmarks: {file: landmarks.ply, source: extracted from cylinder.ply, count: 802}
parameters:
  footprint: {D: 1.3, alpha: 0.515, beta: 0.485, gamma: 0.5}
  collision: {rho: 0.5, structure: true, obstacles: 0}
  planner:
    duration: 60.0
    dt: 0.01
    max_speed: 0.5
    max_turn_rate: 1.0
    gain_v: 1.0
    gain_w: 1.0
    turn_below: 0.05
    seed: 0
    initial_assignment: best
    line_of_sight: false
    grad_tol: 0.01
    step_halvings: 6
    bounds:
      min: [-3.0, -3.0, 0.3]
      max: [3.0, 3.0, 2.5]
    exchange: {speed_below: 0.05, min_interval: 1.0, max_interval: 5.0, partner: round-robin, range: null}
converged: true
reason: 'Voronoi tessellation at t=12.26 s: every agent still and a full round of exchanges moved no landmark'
t_end: 12.26
steps: 1226
total_cov: -486.071269
agents:
- name: neo1
  present: true
  position: [-0.110402593, -1.36792127, 0.809473081]
  direction: [0.0809370818, 0.996719213, 0.0]
  landmarks: 401
  cov: -242.606994
  gradient_p: 0.00116
  gradient_u: 0.001122
  held: false
  pitch_deg: 0.0
  camera_pitch_deg: [0.0, 0.0]
  on_pitch_bound: fixed
- name: neo2
  present: true
  position: [0.0779662117, 1.36920168, 0.809278378]
  direction: [-0.0515844943, -0.998668634, 0.0]
  landmarks: 401
  cov: -243.464275
  gradient_p: 0.008805
  gradient_u: 0.008525
  held: false
  pitch_deg: 0.0
  camera_pitch_deg: [0.0, 0.0]
  on_pitch_bound: fixed
voronoi: {max_vis_gap: 0.0, max_gradient: 0.008805, gradient_tol: 0.01, passed: true}
exchanges:
  count: 15
  landmarks_moved: 24
  with_moves:
  - [5.0, neo1, neo2, 2]
  - [5.0, neo2, neo1, 8]
  - [6.26, neo1, neo2, 3]
  - [7.02, neo2, neo1, 7]
  - [7.26, neo1, neo2, 2]
  - [8.02, neo2, neo1, 1]
  - [8.26, neo1, neo2, 1]
separation:
  min_between_agents: 2.44837
  pair: [neo1, neo2]
  t: 2.42
  min_to_structure: 1.15807
