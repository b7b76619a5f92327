# Parameters of the `bumpers` node (mobi_bumpers). Every field of BumpersNodeSettings; the
# interpretation rules and covariances are in docs/bumpers.md.
bumpers:
  ros__parameters:
    base_frame: "base_link"            # frame of BumperState in and of ContactArray out
    robot_description: ""              # robot.yaml path ('' = the shipped one)
