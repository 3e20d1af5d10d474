"""Pose from 2D-3D correspondences."""
