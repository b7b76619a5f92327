# Parameters of the `planner` node (mobi_planner.planner_node; docs/planner.md). The same values are
# the dataclass defaults (PlannerSettings).
planner:
  ros__parameters:
    plan: ""                          # a-priori plan file (mobi_plan/1); '' = the shipped default hallway's
    map_frame: map                    # frame id of the map
    odom_frame: odom                  # frame id of odometry
    use_worldmodel: true              # stop and sense, follow the world model's map (false: odometry and the sketch alone)
    speed: 0.4                        # cruise speed along halls [m/s]
    accel: 0.4                        # tangential and lateral acceleration limit [m/s^2]
    yaw_rate: 0.5                     # yaw rate limit [rad/s]
    creep_speed: 0.15                 # doorway passage speed (guarded creep) [m/s]
    margin: 0.12                      # kept beyond the robot's radius from walls and points found [m]
    sense_sigma: 0.05                 # sense where the predicted position 1-sigma (odometry model) would pass this [m]
    min_spacing: 0.8                  # legs between stops at least [m]
    max_spacing: 2.5                  # legs between stops at most [m]
    map_spacing: 1.2                  # ... and at most this, split evenly, in a hall not found yet [m]
    approach: 0.45                    # point in front of a doorway on its axis [m]
    door_realign: 0.08                # move in front of the found door and sense again when the stop is off by more [m]
    pan_angles: [2.3, 1.5, 0.75, -0.75, -1.5, -2.3]  # head pans of each sense [rad]; swept in order, the other way at the next stop (4 pans left 0-2 points merged per stop)
    door_pans: [-0.5, 0.0, 0.5]       # extra pans about the door's bearing at a door stop [rad]
    door_look_aside: 1.0              # a door not found from in front is looked for from this far past it along the hall (before it where the hall ends), then back [m] (0 = off)
    use_sonar: true                   # a sonar scan at every stop
    sense_at_approach: true           # creep to `approach` in front of a door and view from there (no scan) before passing it
    resense_before_door: true         # views again (no scan) before passing a door when the last stop's scan turned the base
    max_replans: 3                    # replans after obstructions before giving up
    heartbeat_period: 0.1             # base/heartbeat every this much sim time [s]
    lockstep: false                   # answer the sim's ticks as lockstep participant 'planner' (set by the launcher from the profile)
    lockstep_lookahead: 0.2           # let the sim run this much sim time past each tick answered [s]; answers once per half of it (docs/lockstep.md)
    leg_timeout: 300.0                # wait for a leg's result [s, wall]
    sense_timeout: 300.0              # wait for a sense's result [s, wall]
    server_lost_after: 5.0            # a sense whose server left the graph this long is lost (its node died) [s, wall]
    server_restart_timeout: 120.0     # then wait this long for the restarted world model, and sense again [s, wall]
    accept_timeout: 5.0               # a goal not answered within this is sent again [s, wall]
    robot_description: ""             # robot.yaml path ('' = the shipped one)
