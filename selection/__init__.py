"""Cleaning-point selection (the paper's Algorithm 1): pure functions over arrays.

In progress (issue 3): ``outliers`` holds the statistical outlier removal, exact and by the
fast image-space path; ``voxels`` the reach filter, voxel down-sampling to the real point
nearest each centroid, and the non-target buffer. Normals, the orchestration into one
``select`` call, the Open3D reference and the CLI outputs are to come.
"""
