"""Simulated building and robot hardware for Mobi: world file, omni base physics, encoders, sonar, bumpers, cameras."""
