# Every node of the stack on one host (robot side and offboard). Nodes are added here as their
# modules arrive; a node whose module does not exist yet is simply not listed (the launcher
# refuses unknown modules).
format: mobi_profile/1
description: the whole stack on one host - sim, base and every offboard node that exists
sim_node: sim
stop: {sigint_timeout: 5.0, sigterm_timeout: 3.0, sigkill_timeout: 2.0}
# The sim advances a control period only when the base and the planner have answered the last one (docs/lockstep.md);
# --no-lockstep runs it free, for wall-clock measurements.
lockstep: {participants: [base, planner], timeout: 2.0, on_timeout: continue}
# Command authority (docs/authority.md): the base moves only on commands signed with the run's key,
# which the launcher writes to <run-dir>/command.key and hands to the commanders below (the planner's
# legs, the sonar node's rotations); `mobi teleop --key-file` signs too. --no-authority turns it off.
authority: {base: base, commanders: [planner, sonar]}
nodes:
  - name: sim
    module: mobi_sim.sim_node
    host: robot
    params: [pkg://mobi_sim/config/sim.yaml]
    use_sim_time: false
    restart: never
    required: true
  - name: base
    module: mobi_base.base_node
    host: robot
    params: [pkg://mobi_base/config/base.yaml, pkg://mobi_base/config/base_autonomy.yaml]
    restart: on-failure
    max_restarts: 3
    restart_delay: 0.5
  - name: stereo
    module: mobi_stereo.stereo_node
    host: offboard               # the VAX of 1987
    params: [pkg://mobi_stereo/config/stereo.yaml]
    parameters: {continuous: false, reliable_images: true}   # only the pairs the world model captures (saves a core's fifth); images reliable: a loaded machine drops best-effort ones (seen: every left image of a run lost at load 30)
    restart: on-failure
    max_restarts: 3
    restart_delay: 0.5
  - name: sonar
    module: mobi_sonar.sonar_node
    host: offboard               # the Lisp machine's sonar model
    params: [pkg://mobi_sonar/config/sonar.yaml]
    restart: on-failure
    max_restarts: 3
    restart_delay: 0.5
  - name: bumpers
    module: mobi_bumpers.bumpers_node
    host: offboard               # the Lisp machine's bumper model
    params: [pkg://mobi_bumpers/config/bumpers.yaml]
    restart: on-failure
    max_restarts: 3
    restart_delay: 0.5
  - name: worldmodel
    module: mobi_worldmodel.worldmodel_node
    host: offboard               # the Lisp machine's world model
    params: [pkg://mobi_worldmodel/config/worldmodel.yaml]
    parameters: {snapshot: "{run_dir}/worldmodel.snapshot.json"}   # kill -9 and restarted: restores every frame
    restart: on-failure
    max_restarts: 3
    restart_delay: 0.5
  - name: planner
    module: mobi_planner.planner_node
    host: offboard               # the Lisp machine's planner
    params: [pkg://mobi_planner/config/planner.yaml]
    restart: on-failure
    max_restarts: 3
    restart_delay: 0.5
  - name: viewer
    module: mobi_viewer.viewer_node
    host: offboard               # the Lisp machine's graphical status display (docs/viewer.md)
    params: [pkg://mobi_viewer/config/viewer.yaml]
    use_sim_time: false          # wall-clock timers; the run's clock is sampled from /clock (no callback per tick)
    restart: on-failure
    max_restarts: 3
    restart_delay: 0.5
