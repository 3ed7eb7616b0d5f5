"""Shared formats every stage reads and writes: PLY, the landmark file, the open3d loader and the
atomic output folders."""
