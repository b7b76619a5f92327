"""Onboard base of Mobi: kinematics, odometry with covariance, trajectories, trajectory following, e-stop."""
