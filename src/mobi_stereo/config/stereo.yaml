# Parameters of the `stereo` node (mobi_stereo). Every field of StereoNodeSettings and
# StereoSettings (edges + matching + head); descriptions in docs/stereo.md and `ros2 param describe`.
stereo:
  ros__parameters:
    rate: 2.0                             # most pairs processed per second [Hz] (0: every pair)
    continuous: true                      # process pairs as they come (at most rate Hz); false: only those stereo/capture asks for
    stamp_tolerance: 0.000001             # left/right stamps within this are one pair [s]
    head_state_tolerance: 0.2             # largest gap between the pair's stamp and a pan_tilt/state [s]
    capture_timeout: 5.0                  # how long stereo/capture waits for the next pair [s, wall]
    head_state_wait: 2.0                  # then how long it waits for a pan_tilt/state at or after the pair [s, wall]
    reliable_images: false                # subscribe to the images reliably (a lossy link: docs/two_hosts.md)
    base_frame: "base_link"               # frame of the published verticals
    robot_description: ""                 # robot.yaml path ('' = the shipped one)
    min_depth: 0.5                        # nearest depth searched [m]
    max_depth: 15.0                       # farthest depth searched [m]
    row_tolerance: 4.0                    # extent tolerance [rows]
    row_tolerance_frac: 0.05              # extent tolerance per row of run length
    contrast_tolerance: 4.0               # contrast tolerance [grey]
    contrast_tolerance_frac: 0.15         # contrast tolerance per grey of contrast
    grey_tolerance: 6.0                   # grey-level tolerance either side [grey]
    background_weight: 0.2                # weight of the worse-matching side's grey
    max_cost: 3.0                         # largest accepted matching cost
    ambiguity_margin: 0.5                 # runner-up must cost this much more
    min_contrast: 4.0                     # least grey step of an edge
    noise_k: 3.0                          # threshold on the smoothed gradient in its noise sigmas
    smooth_rows: 5                        # rows of vertical box smoothing of the gradient (odd)
    min_run: 20                           # least vertical support of an edge [rows]
    max_gap: 2                            # gaps in the support bridged [rows]
    min_sharpness: 0.3                    # least peak sharpness (b - (a + c)/2) / b of the profile (a step: 0.5)
    min_snr: 5.0                          # least peak of the mean profile in its noise sigmas s_n / sqrt(2 N)
    shape_weight: 1.0                     # weight of the shape term |5-tap centroid - parabola| in sigma (0: off)
    trim_frac: 0.15                       # fraction of the run left out at each end for the fit and the greys
    dedup_px: 1.5                         # runs closer than this [px] are one edge (the longest run's fit)
    shoulder_px: 2.5                      # an edge this close [px] to a much stronger one of the other polarity is its shoulder (dropped)
    shoulder_ratio: 2.0                   # strength ratio that makes the weaker edge a shoulder
    min_separation: 3.0                   # an edge closer than this [px] to another is crowded
    crowded_sigma: 0.5                    # sigma added in quadrature to a crowded edge [px]
    sigma_floor: 0.072                    # systematic sub-pixel sigma added in quadrature [px]
    fixed_sigma: -1.0                     # if >= 0: this column sigma [px] for every edge instead of the per-edge estimate
    pixel_noise: -1.0                     # image noise sigma [grey]; < 0: estimate from the image
    row_bin: 4                            # rows averaged into one before detection (vertical edges keep their columns; 1: off)
    border_px: 5                          # columns ignored at the image sides and beside the invalid area (the greys either side need 4)
    detilt_min_tilt: 0.005                # below this |tilt| [rad] images are not de-tilted
    sigma_pan: -1.0                       # pan sigma [rad]; < 0: robot.yaml pan_tilt.angle_sigma
    sigma_tilt: -1.0                      # tilt sigma [rad]; < 0: robot.yaml pan_tilt.angle_sigma
    min_extent_fraction: 0.6              # least fraction of the visible rows between horizon and floor line a matched edge must cover (2.5-D check; 0 disables)
    head_x: 0.0                           # pan axis x in base_link [m]
    head_y: 0.0                           # pan axis y in base_link [m]
