"""Stage 2, `covplan plan`: the paper's coverage model, its compiled kernels, the distributed
planner and the plan folder."""
