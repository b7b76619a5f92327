# Defaults of the base node's onboard autonomy (mobi_base.autonomy; docs/base_autonomy.md).
# The same values are the dataclass defaults (SafetySettings, FollowPathSettings, FollowerSettings);
# pass this file after base.yaml to change them (test_follow_path_server checks that they match).
base:
  ros__parameters:
    sonar_frame_prefix: sonar_   # sonar/range frame_id = <prefix>k
    safety:
      creep_max_speed: 0.1       # [m/s] guarded creep (allow_contact goals)
      frontal_half_angle: 0.7853981633974483   # [rad] contact this close to the direction of travel is hard
      max_pair_time: 1.0         # [s] vertex contact (two adjacent bumpers) in a creep
      max_contact_time: 10.0     # [s] one contact in a creep
      max_contact_travel: 0.6    # [m] travelled during one contact in a creep
      max_contacts: 4            # contact onsets allowed within contact_window
      contact_window: 10.0       # [s]
      debounce: 0.1              # [s] shorter releases do not end a contact
      guard_enabled: true        # sonar guard on follow_path goals (not on creeps)
      guard_cone_half_angle: 0.7853981633974483   # [rad] sonars within this angle of the travel direction
      guard_decel: 0.5           # [m/s^2] a in v^2/(2a)
      guard_latency: 0.15        # [s] L in L*v
      guard_margin: 0.15         # [m] (>= sonar min_range - (shell - mount radius): the sonar still sees it)
      guard_stop_speed: 0.02     # [m/s] below: obstructed
      sonar_max_age: 0.5         # [s]
      link_timeout: 1.0          # [s] offboard silence before the watchdog stops the robot; 0 = off
      stop_decel: 0.5            # [m/s^2] controlled stop (watchdog, cancel)
    follow_path:
      feedback_rate: 10.0        # [Hz]
      join_tolerance: 0.05       # [m]
      rotate_first: 0.15         # [rad]
      pose_extrapolation: 0.05   # [s]
      plan_dt: 0.01              # [s]
      max_points: 100            # a goal with more points is refused (planning would stall the control loop)
      max_length: 50.0           # [m] a longer path is refused
      max_duration: 600.0        # [s] a trajectory planned longer than this is refused
    follower:
      k_x: 4.0                   # [1/s]
      k_y: 4.0
      k_theta: 4.0
      max_correction_speed: 0.2  # [m/s]
      max_correction_yaw_rate: 0.5   # [rad/s]
      wheel_speed_margin: 0.95
      scale_recovery_rate: 2.0   # [1/s]
      goal_tolerance_xy: 0.005   # [m]
      goal_tolerance_yaw: 0.005  # [rad]
      settle_timeout: 2.0        # [s]
