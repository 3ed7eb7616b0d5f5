"""Stage 3, `covplan smooth`: TOPPRA time-parameterization of the plan's paths and the trajectory
folder."""
