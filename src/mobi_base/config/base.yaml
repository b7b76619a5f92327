# Parameters of the onboard base node (mobi_base.base_node); descriptions: docs/base.md.
base:
  ros__parameters:
    use_sim_time: true
    robot_description: ""        # empty: mobi_common/config/robot.yaml
    control_rate: 100.0          # wheels/command [Hz, sim time]
    odom_rate: 50.0              # odom at most [Hz]; 0 = every wheels/state
    odom_frame: odom
    base_frame: base_link
    first_frame: F_0
    planar_variance: 1.0e-6
    odometry:                    # SCIENCE.md §2 model fitted to mobi_sim (tools/fit_odometry.py)
      k_r: 2.0e-6                # [m^2/m]
      q: 1.5e-5                  # [rad^2/m]
      k_phi: 2.0e-5              # [rad^2/rad]
    limits:
      max_speed: 0.5             # [m/s]
      max_accel: 0.5             # [m/s^2]
      max_yaw_rate: 0.8          # [rad/s]
      max_yaw_accel: 1.5         # [rad/s^2]
      cmd_timeout: 0.15          # [s] silence before the watchdog fires
      stop_time: 0.25            # [s] ramp to zero after it fires
