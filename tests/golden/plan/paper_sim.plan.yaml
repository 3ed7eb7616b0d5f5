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
    line_of_sight: false
    grad_tol: 0.01
    step_halvings: 6
    bounds:
      min: [-10.0, -10.0, 0.5]
      max: [10.0, 10.0, 10.0]
    exchange: {speed_below: 0.05, min_interval: 1.0, max_interval: 5.0, partner: round-robin, range: null}
converged: true
reason: 'Voronoi tessellation at t=34.08 s: every agent still and a full round of exchanges moved no landmark'
t_end: 34.08
steps: 3408
total_cov: -2553.4357
agents:
- name: uav1
  present: true
  position: [-0.973389879, -2.70450125, 0.5]
  direction: [0.331263038, 0.932144031, 0.146192699]
  landmarks: 223
  cov: -924.597446
  gradient_p: 6.444e-05
  gradient_u: 2.8e-05
  held: true
  pitch_deg: 8.40635
- name: uav2
  present: true
  position: [-2.21548185, 2.27441079, 0.931501748]
  direction: [0.697784252, -0.715749405, 0.0282829856]
  landmarks: 194
  cov: -462.272439
  gradient_p: 5.271e-06
  gradient_u: 1.828e-06
  held: true
  pitch_deg: 1.62071
- name: uav3
  present: true
  position: [2.71373108, 0.626069052, 0.5]
  direction: [-0.965287273, -0.219958349, 0.140850294]
  landmarks: 242
  cov: -1157.0776
  gradient_p: 9.072e-05
  gradient_u: 4.23e-05
  held: true
  pitch_deg: 8.09705
- name: uav4
  present: true
  position: [0.0338294693, -0.00815075925, 4.84471281]
  direction: [-0.000874983487, 0.000715420818, -0.999999361]
  landmarks: 112
  cov: -9.48821142
  gradient_p: 0.003764
  gradient_u: 0.0005224
  held: false
  pitch_deg: -89.9352
voronoi: {max_vis_gap: 0.0, max_gradient: 0.003764, gradient_tol: 0.01, passed: true}
exchanges:
  count: 104
  landmarks_moved: 211
  with_moves:
  - [3.77, uav2, uav3, 1]
  - [4.05, uav1, uav3, 8]
  - [4.95, uav3, uav1, 6]
  - [5.62, uav4, uav3, 15]
  - [6.98, uav4, uav1, 16]
  - [8.58, uav1, uav3, 1]
  - [9.28, uav4, uav3, 11]
  - [10.33, uav4, uav1, 10]
  - [10.62, uav3, uav2, 1]
  - [11.53, uav1, uav2, 1]
  - [12.38, uav4, uav3, 8]
  - [13.38, uav4, uav1, 11]
  - [14.4, uav3, uav2, 6]
  - [15.53, uav1, uav2, 2]
  - [15.57, uav4, uav3, 11]
  - [16.78, uav4, uav1, 10]
  - [18.01, uav3, uav2, 13]
  - [18.91, uav1, uav2, 4]
  - [19.04, uav4, uav3, 17]
  - [20.81, uav4, uav1, 14]
  - [23.13, uav3, uav2, 1]
  - [23.14, uav1, uav2, 12]
  - [23.69, uav4, uav3, 16]
  - [24.44, uav1, uav3, 2]
  - [26.11, uav4, uav1, 8]
  - [26.38, uav3, uav1, 1]
  - [27.08, uav1, uav2, 1]
  - [27.38, uav3, uav2, 1]
  - [28.08, uav1, uav3, 2]
  - [31.08, uav1, uav3, 1]
separation:
  min_between_agents: 3.01507
  pair: [uav1, uav2]
  t: 0.21
  min_to_structure: 1.62366
