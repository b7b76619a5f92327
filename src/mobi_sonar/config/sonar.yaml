# Parameters of the sonar node (mobi_sonar.sonar_node; docs/sonar.md lists them all).
sonar:
  ros__parameters:
    step_angle_deg: 5.0        # Fig 7: five-degree steps ...
    steps: 72                  # ... a full turn
    readings_per_step: 5       # ... five readings at each
    yaw_rate: 0.5
    passive_period: 0.0        # passive scans on request (sonar/passive_scan)
    use_map: true              # the world model's walls (worldmodel/map) are known walls of every scan
