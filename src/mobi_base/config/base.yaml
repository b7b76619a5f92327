# Parameters of the onboard base node (mobi_base.base_node); descriptions: docs/base.md.
base:
  ros__parameters:
    use_sim_time: true
    robot_description: ""        # empty: mobi_common/config/robot.yaml
    control_rate: 100.0          # wheels/command [Hz, sim time]
    odom_rate: 50.0              # odom at most [Hz]; 0 = every wheels/state
    publish_tf: true             # odom->base_link and the head on /tf, sensor frames on /tf_static (docs/tf.md)
    odom_frame: odom
    base_frame: base_link
    first_frame: F_0
    planar_variance: 1.0e-6
    lockstep: false              # true: answer every wheels/state tick of a lockstep sim (the launcher sets it
                                 # for the participants of a lockstep profile; docs/lockstep.md)
    odometry:                    # SCIENCE.md §2 model fitted to mobi_sim (tools/fit_odometry.py, docs/base.md)
      k_r: 7.0e-5                # [m^2/m]   along-track variance per metre
      q: 3.21e-4                 # [rad^2/m] heading random walk per metre
      k_phi: 1.46e-4             # [rad^2/rad] heading variance per radian turned
      k_xy_phi: 1.69e-5          # [m^2/rad] position variance per axis per radian turned
    limits:
      max_speed: 0.4             # [m/s]
      max_accel: 0.5             # [m/s^2]
      max_yaw_rate: 0.6          # [rad/s]
      max_yaw_accel: 1.5         # [rad/s^2]
      cmd_timeout: 0.1           # [s] silence before the watchdog fires (publish cmd_vel at >= 20 Hz)
      stop_time: 0.15            # [s] ramp to zero after it fires
