covplan: 0.1.0
mission: {name: paper-sim, file: paper_sim.yaml}
landmarks: {file: landmarks.ply, source: extracted from sim_cylinder.ply, count: 711}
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
    exchange: {speed_below: 0.05, min_interval: 1.0, max_interval: 5.0, partner: round-robin, range: null,
      round_robin_every: 4, min_gain: 0.01}
converged: true
reason: 'Voronoi tessellation at t=36.40 s: every agent still and a full round of exchanges moved no landmark'
t_end: 36.4
steps: 3640
total_cov: -1616.54985
agents:
- name: uav1
  present: true
  position: [-1.04107161, -2.96453065, 0.912337791]
  direction: [0.331512152, 0.942903786, 0.0321269979]
  landmarks: 196
  cov: -501.629245
  gradient_p: 3.955e-05
  gradient_u: 1.636e-05
  held: true
  pitch_deg: 1.84106
- name: uav2
  present: true
  position: [-2.21962947, 2.2620625, 0.907018481]
  direction: [0.700082055, -0.713199787, 0.035088162]
  landmarks: 195
  cov: -473.895189
  gradient_p: 1.935e-05
  gradient_u: 8.156e-06
  held: true
  pitch_deg: 2.01082
- name: uav3
  present: true
  position: [2.97943373, 0.677332858, 0.888893196]
  direction: [-0.974318338, -0.221995667, 0.0377054305]
  landmarks: 208
  cov: -631.53635
  gradient_p: 5.61e-06
  gradient_u: 2.292e-06
  held: true
  pitch_deg: 2.16087
- name: uav4
  present: true
  position: [0.0339431195, -0.00825903659, 4.8428066]
  direction: [-0.000921732317, 0.000758808448, -0.999999287]
  landmarks: 112
  cov: -9.48906058
  gradient_p: 0.004412
  gradient_u: 0.0005637
  held: false
  pitch_deg: -89.9316
voronoi: {max_vis_gap: 0.0, min_gain: 0.01, max_gradient: 0.004412, gradient_tol: 0.01, passed: true}
exchanges:
  count: 116
  landmarks_moved: 192
  with_moves:
  - [3.62, uav3, uav2, 1]
  - [3.67, uav1, uav2, 1]
  - [4.03, uav2, uav3, 1]
  - [5.62, uav4, uav3, 14]
  - [6.93, uav4, uav1, 14]
  - [9.1, uav4, uav3, 9]
  - [10.1, uav4, uav1, 11]
  - [12.19, uav4, uav3, 7]
  - [13.19, uav4, uav1, 8]
  - [14.13, uav3, uav2, 1]
  - [15.19, uav4, uav3, 8]
  - [16.19, uav4, uav1, 9]
  - [17.22, uav3, uav2, 15]
  - [18.3, uav4, uav3, 12]
  - [19.65, uav4, uav1, 9]
  - [21.85, uav3, uav2, 4]
  - [21.91, uav4, uav3, 19]
  - [23.95, uav4, uav1, 13]
  - [25.26, uav1, uav2, 8]
  - [25.75, uav3, uav2, 1]
  - [26.38, uav1, uav3, 1]
  - [27.02, uav4, uav3, 11]
  - [28.38, uav1, uav2, 12]
  - [29.41, uav4, uav1, 3]
separation:
  min_between_agents: 3.02682
  pair: [uav1, uav2]
  t: 0.16
  min_to_structure: 1.62366
