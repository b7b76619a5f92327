# Defaults of the `sim` node (mobi_sim.sim_node.SimSettings; `ros2 param describe /sim <name>`).
sim:
  ros__parameters:
    world: ""                 # empty = mobi_sim/worlds/default_hallway.yaml
    robot: ""                 # empty = mobi_common/config/robot.yaml
    seed: 0
    start_pose: [.nan, .nan, .nan]   # [x, y, yaw]; any NaN = the world's robot_start
    rate: 1.0                 # real-time factor; 0 = as fast as possible (the launcher's --rate)
    physics_rate: 200.0       # Hz, sim time
    steps_per_spin: 40        # rate 0: physics steps per executor turn (wheel commands are taken between every step)
    clock_every: 1            # /clock every physics step
    wheel_state_rate: 50.0    # Hz, sim time
    ground_truth_rate: 50.0   # Hz, sim time; 0 = every step
    command_timeout: 1.0      # s of silence on wheels/command before the motors stop; 0 = never
    radius_sigma: 0.0005      # per-run relative wheel radius error (sigma)
    slip_sigma: 0.045         # wheel slip, rad^0.5 (heading random walk ~3.1e-4 rad^2/m)
    motor_tau: 0.05           # s
    collide: true
    encoder_ticks: 0          # 0 = robot.yaml's wheels.encoder_ticks
    encoder_random_phase: true
    devices: [sonar, bumpers, cameras]
    map_frame: map
    base_frame: base_link
    lockstep:                 # docs/lockstep.md; the launcher sets these from the profile's lockstep key
      participants: [none]    # names the sim waits for each wheels/state period; none = free running
      timeout: 2.0            # wall s before a silent participant is reported
      on_timeout: continue    # continue (drop it; a silent base = stopped motors) | hold
      join_timeout: 120.0     # wall s the run waits at t = 0 for every participant
