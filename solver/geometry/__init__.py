"""Geometry of rays and frames: rotations, similarity transforms, intersection, epipolar lines."""
