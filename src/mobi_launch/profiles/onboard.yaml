# The robot's host of a two-host run (docs/two_hosts.md): the simulated hardware (sim) and the
# onboard base (the 32016's job). Its partner is the `offboard` profile on the other host, joined
# by the radio link (`mobi netns`). The one-host run of the whole stack stays the `sim` profile.
# Start order is list order; the launcher stops the nodes in reverse order.
format: mobi_profile/1
description: onboard host of a two-host run - simulated hardware (sim) and the base; offboard runs elsewhere
sim_node: sim
stop: {sigint_timeout: 5.0, sigterm_timeout: 3.0, sigkill_timeout: 2.0}
# The sim waits for the base (on this host) and for the planner across the link (docs/lockstep.md).
# A planner answer the link lost is repaired by DDS within tens of milliseconds; a link that is cut
# makes the planner late: after `timeout` wall seconds the sim reports it (lockstep.late.planner)
# and goes on without it (on_timeout: continue), so the base's link watchdog, in sim time, stops
# the robot. The planner rejoins when its answers arrive again.
lockstep: {participants: [base, planner], timeout: 2.0, on_timeout: continue}
# Command authority (docs/authority.md): the base (onboard) moves only on commands signed by the
# commanders (offboard) with the run's key; both launchers get the same --authority-key FILE.
authority: {base: base, commanders: [planner, sonar]}
nodes:
  - name: sim
    module: mobi_sim.sim_node
    host: robot
    params: [pkg://mobi_sim/config/sim.yaml]
    use_sim_time: false          # the sim is the clock source (/clock)
    restart: never               # a restarted sim would send the clock back to zero
    required: true               # without the sim nothing else means anything: stop all
  - name: base
    module: mobi_base.base_node
    host: robot
    params: [pkg://mobi_base/config/base.yaml, pkg://mobi_base/config/base_autonomy.yaml]
    restart: on-failure
    max_restarts: 3
    restart_delay: 0.5
