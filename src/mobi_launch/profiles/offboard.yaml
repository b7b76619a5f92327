# The offboard host of a two-host run (docs/two_hosts.md): the VAX's and the Lisp machine's work
# (stereo, sonar and bumper models, the world model, the planner). Its partner is the `onboard`
# profile (sim and base) on the other host, joined by the radio link (`mobi netns`); the sim there
# waits for this host's planner in lockstep (the onboard profile names it), so the planner is
# started as a lockstep participant here. The one-host run of the whole stack stays the `sim` profile.
format: mobi_profile/1
description: offboard host of a two-host run - stereo, sonar, bumpers, worldmodel, planner; sim and base run onboard
stop: {sigint_timeout: 5.0, sigterm_timeout: 3.0, sigkill_timeout: 2.0}
# Command authority (docs/authority.md): the base (onboard) moves only on commands signed by the
# commanders (offboard) with the run's key; both launchers get the same --authority-key FILE.
authority: {base: base, commanders: [planner, sonar]}
nodes:
  - name: stereo
    module: mobi_stereo.stereo_node
    host: offboard               # the VAX of 1987
    params: [pkg://mobi_stereo/config/stereo.yaml]
    # only the pairs the world model captures; images subscribed reliably: across the lossy link a
    # best-effort image (hundreds of fragments) would never arrive whole
    parameters: {continuous: false, reliable_images: true}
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
    restart: on-failure
    max_restarts: 3
    restart_delay: 0.5
  - name: planner
    module: mobi_planner.planner_node
    host: offboard               # the Lisp machine's planner
    params: [pkg://mobi_planner/config/planner.yaml]
    # the onboard sim waits for its answers (onboard.yaml); each answer lets it run 0.2 s of sim
    # time ahead, so that an answer the lossy link must repair does not stall every tick (its goals
    # start up to 0.2 s later; its heartbeats, stamped with the tick, stay within the base's 1 s
    # link timeout)
    parameters: {lockstep: true, lockstep_lookahead: 0.2}
    restart: on-failure
    max_restarts: 3
    restart_delay: 0.5
  - name: viewer
    module: mobi_viewer.viewer_node
    host: offboard               # the Lisp machine's graphical status display (docs/viewer.md); its page is
                                 # served inside the offboard namespace (reach it there, e.g. ip netns exec)
    params: [pkg://mobi_viewer/config/viewer.yaml]
    use_sim_time: false          # wall-clock timers; the run's clock is sampled from /clock
    restart: on-failure
    max_restarts: 3
    restart_delay: 0.5
