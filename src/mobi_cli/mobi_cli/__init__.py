"""mobi_cli: ros2cli's everyday verbs (topic, node, param, service, action) on rclpy, and a keyboard
teleop for the omni base. See docs/cli.md."""
