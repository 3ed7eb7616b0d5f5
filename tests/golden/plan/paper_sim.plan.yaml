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
      min: [-10.0, -10.0, 0.0]
      max: [10.0, 10.0, 10.0]
    exchange: {speed_below: 0.05, min_interval: 1.0, max_interval: 5.0, partner: round-robin, range: null}
converged: true
reason: 'Voronoi tessellation at t=49.79 s: every agent still and a full round of exchanges moved no landmark'
t_end: 49.79
steps: 4979
total_cov: -2442.65238
agents:
- name: uav1
  present: true
  position: [-0.350061925, -2.60294364, 0.0]
  direction: [0.12699155, 0.943267888, 0.306787935]
  landmarks: 257
  cov: -1341.98663
  gradient_p: 0.0005657
  gradient_u: 0.0002676
  held: false
- name: uav2
  present: true
  position: [-2.38247864, 1.96977359, 0.918649736]
  direction: [0.770578523, -0.636558768, 0.0316492469]
  landmarks: 213
  cov: -605.785355
  gradient_p: 0.001254
  gradient_u: 0.0005019
  held: false
- name: uav3
  present: true
  position: [2.96584552, 1.03784767, 0.890934895]
  direction: [-0.943078367, -0.330446492, 0.0375274535]
  landmarks: 189
  cov: -485.39442
  gradient_p: 5.386e-07
  gradient_u: 2.129e-07
  held: true
- name: uav4
  present: true
  position: [0.032587204, -0.00654069139, 4.85508212]
  direction: [-0.000378882929, 8.39753942e-05, -0.999999925]
  landmarks: 112
  cov: -9.48597277
  gradient_p: 5.558e-05
  gradient_u: 1.626e-07
  held: false
voronoi: {max_vis_gap: 0.0, max_gradient: 0.001254, gradient_tol: 0.01, passed: true}
exchanges:
  count: 168
  landmarks_moved: 220
  with_moves:
  - [3.52, uav3, uav2, 1]
  - [3.67, uav2, uav3, 1]
  - [5.52, uav3, uav1, 1]
  - [5.6, uav4, uav3, 15]
  - [5.67, uav2, uav1, 3]
  - [6.97, uav4, uav1, 17]
  - [9.28, uav4, uav3, 11]
  - [10.34, uav4, uav1, 13]
  - [11.84, uav1, uav2, 5]
  - [12.55, uav4, uav3, 6]
  - [13.55, uav4, uav1, 9]
  - [15.55, uav4, uav3, 7]
  - [15.8, uav1, uav2, 7]
  - [16.55, uav4, uav1, 12]
  - [18.87, uav4, uav3, 7]
  - [19.87, uav4, uav1, 17]
  - [20.75, uav3, uav2, 1]
  - [21.56, uav1, uav2, 4]
  - [22.65, uav4, uav3, 13]
  - [23.99, uav3, uav1, 1]
  - [24.39, uav4, uav1, 16]
  - [24.99, uav3, uav2, 14]
  - [25.79, uav1, uav2, 3]
  - [27.79, uav4, uav3, 8]
  - [28.79, uav1, uav2, 2]
  - [28.83, uav3, uav2, 5]
  - [30.02, uav4, uav1, 2]
  - [30.83, uav3, uav1, 1]
  - [31.79, uav1, uav2, 1]
  - [33.83, uav3, uav1, 1]
  - [34.79, uav1, uav2, 2]
  - [36.83, uav3, uav1, 2]
  - [37.79, uav1, uav2, 3]
  - [39.83, uav3, uav1, 1]
  - [40.79, uav1, uav2, 3]
  - [43.79, uav1, uav2, 4]
  - [46.79, uav1, uav2, 1]
separation:
  min_between_agents: 3.04138
  pair: [uav2, uav3]
  t: 0.0
  min_to_structure: 1.62399
