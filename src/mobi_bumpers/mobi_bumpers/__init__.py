"""Bumper interpretation: contacts to Gaussian contact features."""
