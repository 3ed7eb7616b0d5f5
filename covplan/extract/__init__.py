"""Stage 1, `covplan extract`: structure reading, voxel grid, PCA normals and their outward
orientation."""
