# What runs on the robot's side: the simulated hardware and the onboard base (the 32016's job).
# Start order is list order; the launcher stops the nodes in reverse order.
format: mobi_profile/1
description: robot side - simulated hardware (sim) and the onboard base (base)
sim_node: sim
stop: {sigint_timeout: 5.0, sigterm_timeout: 3.0, sigkill_timeout: 2.0}
# The sim advances a control period only when the base has answered the last one (docs/lockstep.md);
# --no-lockstep runs it free, for wall-clock measurements.
lockstep: {participants: [base], timeout: 2.0, on_timeout: continue}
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
