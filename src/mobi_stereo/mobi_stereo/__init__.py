"""Stereo vision of vertical edges with a covariance per point."""
