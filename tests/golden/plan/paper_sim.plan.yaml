covplan: 0.1.0
mission: {name: paper-sim, file: paper_sim.yaml}
landmarks: {file: landmarks.ply, source: extracted from sim_cylinder.ply, count: 771}
parameters:
  footprint: {D: 2.5, alpha: 0.515, beta: 0.485, gamma: 1.0}
  collision: {rho: 0.5, structure: false, obstacles: 0}
  planner:
    duration: 100.0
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
      min: [-10.0, -10.0, 0.5]
      max: [10.0, 10.0, 10.0]
    exchange: {speed_below: 0.05, min_interval: 1.0, max_interval: 5.0, partner: round-robin, range: null,
      min_gain: 0.01}
converged: true
reason: 'Voronoi tessellation at t=35.28 s: every agent still and a full round of exchanges moved no landmark'
t_end: 35.28
steps: 3528
total_cov: -2553.46203
agents:
- name: uav1
  present: true
  position: [-0.969768194, -2.69873151, 0.5]
  direction: [0.331394799, 0.932255987, 0.145176659]
  landmarks: 224
  cov: -939.14308
  gradient_p: 3.3e-06
  gradient_u: 1.519e-06
  held: true
- name: uav2
  present: true
  position: [-2.21547851, 2.27441157, 0.931506644]
  direction: [0.697783386, -0.715750324, 0.0282810999]
  landmarks: 194
  cov: -462.272439
  gradient_p: 1.181e-06
  gradient_u: 4.525e-07
  held: true
- name: uav3
  present: true
  position: [2.71883076, 0.628752923, 0.5]
  direction: [-0.965171413, -0.21985385, 0.141804188]
  landmarks: 241
  cov: -1142.55794
  gradient_p: 2.655e-05
  gradient_u: 1.246e-05
  held: true
- name: uav4
  present: true
  position: [0.0338162073, -0.00789021281, 4.84376083]
  direction: [-0.000871077679, 0.000614458691, -0.999999432]
  landmarks: 112
  cov: -9.48857033
  gradient_p: 0.004027
  gradient_u: 0.0004704
  held: false
voronoi: {max_vis_gap: 0.001408, min_gain: 0.01, max_gradient: 0.004027, gradient_tol: 0.01, passed: true}
exchanges:
  count: 111
  landmarks_moved: 210
  with_moves:
  - [3.77, uav2, uav3, 1]
  - [4.05, uav1, uav3, 8]
  - [4.95, uav3, uav1, 5]
  - [5.62, uav4, uav3, 14]
  - [6.91, uav4, uav1, 16]
  - [8.49, uav1, uav3, 1]
  - [9.2, uav3, uav1, 1]
  - [9.22, uav4, uav3, 11]
  - [10.26, uav4, uav1, 10]
  - [10.57, uav3, uav2, 1]
  - [11.45, uav1, uav2, 1]
  - [12.3, uav4, uav3, 8]
  - [13.3, uav4, uav1, 11]
  - [14.28, uav3, uav2, 6]
  - [15.45, uav1, uav2, 2]
  - [15.47, uav4, uav3, 10]
  - [16.59, uav4, uav1, 9]
  - [17.9, uav3, uav2, 13]
  - [18.65, uav1, uav2, 3]
  - [18.78, uav4, uav3, 17]
  - [20.51, uav4, uav1, 14]
  - [22.84, uav1, uav2, 11]
  - [22.91, uav3, uav2, 1]
  - [23.32, uav4, uav3, 15]
  - [24.06, uav1, uav3, 2]
  - [25.52, uav4, uav1, 11]
  - [26.63, uav1, uav2, 3]
  - [27.01, uav3, uav2, 1]
  - [27.63, uav1, uav3, 3]
  - [29.28, uav4, uav3, 1]
separation:
  min_between_agents: 3.01507
  pair: [uav1, uav2]
  t: 0.21
  min_to_structure: 1.62366
