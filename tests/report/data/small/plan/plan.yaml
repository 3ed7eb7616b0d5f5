covplan: 0.1.0
mission: {name: report-small, file: small.yaml}
landmarks: {file: landmarks.ply, source: extracted from sim_cylinder.ply, count: 86}
parameters:
  footprint: {D: 2.5, alpha: 0.515, beta: 0.485, gamma: 1.0}
  collision: {rho: 0.5, structure: false, obstacles: 0}
  planner:
    duration: 20.0
    dt: 0.02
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
      min: [-10.0, -10.0, 0.5]
      max: [10.0, 10.0, 10.0]
    exchange: {speed_below: 0.05, min_interval: 1.0, max_interval: 5.0, partner: border, range: null,
      round_robin_every: 4, min_gain: 0.01}
converged: true
reason: 'Voronoi tessellation at t=5.98 s: every agent still and a full round of exchanges moved no landmark'
t_end: 5.98
steps: 299
total_cov: -558.182436
agents:
- name: uav1
  present: true
  position: [-1.80131772, -1.80020295, 1.14488583]
  direction: [0.706415787, 0.706498889, -0.0428492205]
  landmarks: 35
  cov: -244.91529
  gradient_p: 0.006984
  gradient_u: 0.003304
  held: false
  pitch_deg: -2.45583
- name: uav2
  present: true
  position: [1.84652612, 1.8426333, 1.54520011]
  direction: [-0.697034645, -0.695471902, -0.174532337]
  landmarks: 51
  cov: -313.267147
  gradient_p: 0.002086
  gradient_u: 0.0009702
  held: false
  pitch_deg: -10.0514
voronoi: {max_vis_gap: 0.0, min_gain: 0.01, max_gradient: 0.006984, gradient_tol: 0.01, passed: true}
exchanges:
  count: 8
  landmarks_moved: 1
  with_moves:
  - [2.88, uav2, uav1, 1]
separation:
  min_between_agents: 4.26146
  pair: [uav1, uav2]
  t: 0.0
  min_to_structure: 1.62991
