# Parameters of the `worldmodel` node (mobi_worldmodel.worldmodel_node; docs/worldmodel.md "The node").
# The same values are the dataclass defaults (WorldModelNodeSettings, MergeSettings, CorrespondSettings).
worldmodel:
  ros__parameters:
    map_frame: map                # frame id of the map (= F_0, the first stop's base_link)
    odom_frame: odom              # frame id of odometry (child of the map->odom correction)
    base_frame: base_link         # frame the verticals must be in
    map_dir: "~/.mobi/maps"       # directory that save/load are confined to
    default_pans: [0.0, 0.75, -0.75, 1.5, -1.5, 2.3, -2.3]   # head pans of a sense goal that gives none [rad]
    tilt: 0.0                     # head tilt during the views [rad]
    max_range: 8.0                # edges farther than this are not used [m]
    view_correlation: true        # joint noise of a view from the common head pan/tilt error (off: edges independent)
    settle_tolerance: 0.01        # head state within this of the target [rad] (5 sigma of the encoders)
    settle_velocity: 0.01         # head slower than this [rad/s]
    settle_count: 2               # consecutive settled head states needed
    settle_timeout: 30.0          # give up a view when the head has not settled [s, wall]
    capture_timeout: 30.0         # wait for stereo/capture and its verticals [s, wall]
    capture_attempts: 3           # captures tried per view (a pair from before the head settled is retaken)
    service_timeout: 15.0         # wait for base/new_frame [s, wall]
    scan_timeout: 600.0           # wait for a sonar rotational scan [s, wall]
    pose_rate: 10.0               # worldmodel/pose between stops, at most [Hz, odom stamps] (0: at stops only)
    planar_variance: 1.0e-06      # variance of z, roll, pitch in the 6x6 pose covariance
    coarse_gate_scale: 9.0        # correspondence pass 1: motion covariance inflation (<= 1: one pass)
    robot_description: ""         # robot.yaml path ('' = the shipped one)
    merge:
      iterations: 10              # IEKF iterations at most (1 = plain EKF)
      tol: 1.0e-10                # IEKF convergence: step norm [m, rad]
      flat_sigma: 10.0            # prior sigma of a point seen for the first time [m]
    correspond:
      gate: 5.991464547107979     # Mahalanobis gate on d^2 (chi2_2 95 %)
      grey_tol: 18.0              # largest grey-level difference either side [0..255]
      contrast_tol: 18.0          # largest contrast difference [grey levels]
