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
    grad_tol: 0.01
    step_halvings: 6
    bounds:
      min: [-3.0, -3.0, 0.3]
      max: [3.0, 3.0, 2.5]
    exchange: {speed_below: 0.05, min_interval: 1.0, max_interval: 5.0, partner: round-robin, range: null}
converged: true
reason: 'Voronoi tessellation at t=12.34 s: every agent still and a full round of exchanges moved no landmark'
t_end: 12.34
steps: 1234
total_cov: -486.073926
agents:
- name: neo1
  present: true
  position: [-0.10935108, -1.36800192, 0.805425401]
  direction: [0.0799190341, 0.996794775, 0.00362278098]
  landmarks: 401
  cov: -242.608042
  gradient_p: 0.00144
  gradient_u: 0.001318
  held: false
- name: neo2
  present: true
  position: [0.0777324296, 1.36921187, 0.809146238]
  direction: [-0.0513582545, -0.998680285, 0.000132117014]
  landmarks: 401
  cov: -243.465884
  gradient_p: 0.008899
  gradient_u: 0.008616
  held: false
voronoi: {max_vis_gap: 0.0, max_gradient: 0.008899, gradient_tol: 0.01, passed: true}
exchanges:
  count: 15
  landmarks_moved: 24
  with_moves:
  - [5.0, neo1, neo2, 2]
  - [5.0, neo2, neo1, 7]
  - [6.34, neo1, neo2, 3]
  - [7.0, neo2, neo1, 6]
  - [7.34, neo1, neo2, 2]
  - [8.0, neo2, neo1, 3]
  - [8.34, neo1, neo2, 1]
separation:
  min_between_agents: 2.44743
  pair: [neo1, neo2]
  t: 2.41
  min_to_structure: 1.15811
