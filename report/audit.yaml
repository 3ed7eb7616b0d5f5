covplan: 0.1.0
inputs: [plan /tmp/i25/w]
surface: reconstructed
voronoi: {max_vis_gap: 0.0, max_gradient: 0.002151, passed: true}
agents:
- name: uav1
  landmarks: 196
  standoff: {D: 2.5, median: 2.789, min: 2.644, max: 3.075, outside_band: false}
  view_angle_deg: {median: 26.32, p90: 52.63}
  seen_by_owner: 1.0
  unseen_why: {out_of_view: 0, too_near: 0, too_far: 0, facing_away: 0, occluded: 0}
  footprint: paper
  camera:
    fov_deg: 90.0
    range: [1.25, 3.75]
    max_incidence_deg: 90.0
    pitch_deg: [-90.0, 90.0]
    direction: [0.331515, 0.942903, 0.0321286]
- name: uav2
  landmarks: 198
  standoff: {D: 2.5, median: 2.797, min: 2.655, max: 3.081, outside_band: false}
  view_angle_deg: {median: 28.67, p90: 52.03}
  seen_by_owner: 1.0
  unseen_why: {out_of_view: 0, too_near: 0, too_far: 0, facing_away: 0, occluded: 0}
  footprint: paper
  camera:
    fov_deg: 90.0
    range: [1.25, 3.75]
    max_incidence_deg: 90.0
    pitch_deg: [-90.0, 90.0]
    direction: [0.68807, -0.724818, 0.0346189]
- name: uav3
  landmarks: 205
  standoff: {D: 2.5, median: 2.736, min: 2.571, max: 3.048, outside_band: false}
  view_angle_deg: {median: 32.4, p90: 57.54}
  seen_by_owner: 1.0
  unseen_why: {out_of_view: 0, too_near: 0, too_far: 0, facing_away: 0, occluded: 0}
  footprint: paper
  camera:
    fov_deg: 90.0
    range: [1.25, 3.75]
    max_incidence_deg: 90.0
    pitch_deg: [-90.0, 90.0]
    direction: [-0.97764, -0.206783, 0.0382123]
- name: uav4
  landmarks: 112
  standoff: {D: 2.5, median: 2.869, min: 2.849, max: 2.896, outside_band: false}
  view_angle_deg: {median: 0.0339, p90: 0.0339}
  seen_by_owner: 1.0
  unseen_why: {out_of_view: 0, too_near: 0, too_far: 0, facing_away: 0, occluded: 0}
  footprint: paper
  camera:
    fov_deg: 90.0
    range: [1.25, 3.75]
    max_incidence_deg: 90.0
    pitch_deg: [-90.0, 90.0]
    direction: [-0.000528257, 0.000266666, -1.0]
coverage:
  landmarks: 711
  seen_by_owner: 1.0
  seen_by_any: 1.0
  unseen: 0
  unseen_by_owner_why: {out_of_view: 0, too_near: 0, too_far: 0, facing_away: 0, occluded: 0}
  standoff_outside_band: []
safety:
  rho: 0.5
  planned:
    between_agents: 3.0414
    pair: [uav1, uav2]
    t: 0.0
    to_structure: 1.6237
    structure_agent: uav1
    structure_t: 0.0
  tolerance: 0.01
  passed: true
  failures: []
