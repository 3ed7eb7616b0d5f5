trajectories: traj
outcome: completed
reason: synthetic flight for the report's browser test
vehicles:
- name: uav1
- name: uav2
