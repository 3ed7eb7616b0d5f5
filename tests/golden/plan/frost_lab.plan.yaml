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
    exchange: {speed_below: 0.05, min_interval: 1.0, max_interval: 5.0, partner: border, range: null,
      round_robin_every: 4, min_gain: 0.01}
converged: true
reason: 'Voronoi tessellation at t=12.66 s: every agent still and a full round of exchanges moved no landmark'
t_end: 12.66
steps: 1266
total_cov: -486.070691
agents:
- name: neo1
  present: true
  position: [-0.10665933, -1.36822784, 0.809473525]
  direction: [0.0773140299, 0.997006791, 0.0]
  landmarks: 401
  cov: -242.605819
  gradient_p: 0.0003539
  gradient_u: 0.0003424
  held: false
  pitch_deg: 0.0
  camera_pitch_deg: [0.0, 0.0]
  on_pitch_bound: fixed
- name: neo2
  present: true
  position: [0.0778790825, 1.36920503, 0.809278088]
  direction: [-0.0515001977, -0.998672984, 0.0]
  landmarks: 401
  cov: -243.464872
  gradient_p: 0.00884
  gradient_u: 0.008559
  held: false
  pitch_deg: 0.0
  camera_pitch_deg: [0.0, 0.0]
  on_pitch_bound: fixed
voronoi: {max_vis_gap: 0.0, min_gain: 0.01, max_gradient: 0.00884, gradient_tol: 0.01, passed: true}
exchanges:
  count: 16
  landmarks_moved: 22
  with_moves:
  - [5.0, neo1, neo2, 1]
  - [5.0, neo2, neo1, 4]
  - [6.66, neo2, neo1, 5]
  - [7.44, neo1, neo2, 3]
  - [7.66, neo2, neo1, 3]
  - [8.44, neo1, neo2, 3]
  - [8.66, neo2, neo1, 3]
separation:
  min_between_agents: 2.44837
  pair: [neo1, neo2]
  t: 2.42
  min_to_structure: 1.15807
