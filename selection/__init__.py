"""Cleaning-point selection (the paper's Algorithm 1): pure functions over arrays.

In progress (issue 3): ``outliers`` holds the statistical outlier removal, exact and by the
fast image-space path; reach filter, voxel down-sampling, buffer and normals are to come.
"""
