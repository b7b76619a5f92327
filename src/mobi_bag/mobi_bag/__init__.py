"""Record, replay and inspect runs as rosbag2 MCAP bags."""
