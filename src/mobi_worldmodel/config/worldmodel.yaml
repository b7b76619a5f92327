# Parameters of the `worldmodel` node (mobi_worldmodel.worldmodel_node; docs/worldmodel.md "The node").
# The same values are the dataclass defaults (WorldModelNodeSettings, MergeSettings, CorrespondSettings).
worldmodel:
  ros__parameters:
    map_frame: map                # frame id of the map (= F_0, the first stop's base_link)
    odom_frame: odom              # frame id of odometry (child of the map->odom correction)
    base_frame: base_link         # frame the verticals must be in
    map_dir: "~/.mobi/maps"       # directory that save/load are confined to
    default_pans: [0.0, 0.46, -0.46, 0.92, -0.92, 1.38, -1.38, 1.84, -1.84, 2.3, -2.3]   # head pans of a sense goal that gives none [rad] (the Fig 11 experiment's)
    tilt: 0.0                     # head tilt during the views [rad]
    max_range: 6.0                # edges farther than this are not used [m] (docs/worldmodel.md: why 6)
    view_correlation: true        # joint noise of a view from the common head pan/tilt error (off: edges independent)
    settle_tolerance: 0.01        # head state within this of the target [rad] (5 sigma of the encoders)
    settle_velocity: 0.01         # head slower than this [rad/s]
    settle_count: 2               # consecutive settled head states needed
    settle_timeout: 30.0          # give up a view when the head has not settled [s, wall]
    capture_timeout: 30.0         # wait for stereo/capture and its verticals [s, wall]
    capture_attempts: 3           # captures per view off the pan (pairs from before the head settled are retaken freely)
    service_timeout: 30.0         # wait for base/new_frame [s, wall]
    service_resend: 2.0           # send it again while unanswered, every [s, wall] (same request_id: no new frame)
    scan_timeout: 600.0           # wait for a sonar rotational scan [s, wall]
    pose_rate: 10.0               # worldmodel/pose between stops, at most [Hz, odom stamps] (0: at stops only)
    planar_variance: 1.0e-06      # variance of z, roll, pitch in the 6x6 pose covariance
    coarse_gate_scale: 25.0       # correspondence pass 1: motion covariance inflation (<= 1: one pass); 5 sigma: scan turns slip more than modelled
    robot_description: ""         # robot.yaml path ('' = the shipped one)
    scan_steps: 6                 # steps of the sense's sonar scan (6 x 5 deg: every bearing; the sensors are 30 deg apart)
    scan_alternate: true          # turn the other way at every other scan (the heading swings back; no leg turns it)
    plan: ""                      # a-priori plan (mobi_plan/1) naming the halls and doors found ('' = unnamed)
    merge:
      iterations: 10              # IEKF iterations at most (1 = plain EKF)
      tol: 1.0e-10                # IEKF convergence: step norm [m, rad]
      flat_sigma: 10.0            # prior sigma of a point seen for the first time [m]
    correspond:
      gate: 5.991464547107979     # Mahalanobis gate on d^2 (chi2_2 95 %)
      grey_tol: 18.0              # largest grey-level difference either side [0..255]
      contrast_tol: 18.0          # largest contrast difference [grey levels]
    hierarchy:                    # walls, halls and doors from the stops' sonar and the map's points (hierarchy.py)
      line_sigma_rho: 0.01        # per-scan model error added to each sonar line's rho [m] ...
      line_sigma_alpha: 0.008726646259971648  # ... and alpha [rad] (0.5 deg) before gating and fusing
      gate: 9.2103                # Mahalanobis gate (chi2_2 99 %) of two lines being one wall
      max_dalpha: 0.13962634015954636  # ... and their normals within this (8 deg), however uncertain [rad]
      max_line_range: 3.5         # lines farther from the robot that saw them are not used [m]
      max_gap: 6.0                # along the line between two pieces of one wall [m]
      min_wall_length: 1.0        # a wall is at least this long; a line of one stop must not be possibly a corner [m]
      min_width: 1.0              # hall width range [m]
      max_width: 4.5
      parallel_tol: 0.06981317007977318   # the two walls of a hall: opposite normals within this [rad] (4 deg)
      min_overlap: 1.0            # the two walls of a hall overlap along at least this [m] ...
      extend: 1.5                 # ... each taken to run on this far beyond what was seen of it [m]
      front: 0.06                 # door edges from this in front of the wall face ... [m]
      behind: 0.3                 # ... to this behind it (the recess) [m]
      jamb_merge: 0.08            # edges this close along the wall are one jamb [m]
      face_tol: 0.03              # jamb edges within this of the front-most are at the wall's face (the door centre's offset) [m]
      door_width: [0.6, 1.3]      # jamb separation of a door [m] ...
      door_nominal: 0.9           # ... the closest to this first [m]
      door_beyond: 3.0            # doors looked for this far beyond the wall's seen ends and the stops beside it [m]
      state_range: 3.0            # door state: sensors farther than this from the door do not vote [m]
      state_incidence: 0.20943951023931956  # ... axis within this of the door's normal [rad] (12 deg)
      state_span: 0.3             # ... axis crosses within this fraction of the width of the centre
      state_tol: 0.12             # ... echo within this of the door plane: the panel (closed) [m]
      state_beyond: 0.35          # ... echo this far beyond the door plane: open [m]
      min_votes: 2                # ... votes needed, with a 2:1 majority
      recess: 0.07                # nominal door recess: the panel's distance behind the face [m]
      wall_points: true           # the map's points on a wall's face (corners, edges) refine its line (covariance intersection)
      point_tol: 0.03             # ... when this close to the face beyond 1 sigma of the line where the point is [m] ...
      point_reach: 5.0            # ... and at most this far beyond what the sonar saw of it [m]
      point_sigma: 0.005          # model error of a point on a face [m]
      door_faces: true            # a found door's jamb faces are a piece of its wall, and sonar lines behind that face
      #                             within its span (a closed door's panel) are left out of the wall (a second pass)
