# Mobi's robot description, shared by every node (simulator, base, sonar, bumpers, stereo, ...).
# Units: metres, radians, seconds. Angles counter-clockwise from the robot's front (x of base_link).
format: mobi_robot/1
name: mobi
body:
  radius: 0.325          # 65 cm cylinder
  height: 1.70
  mass: 60.0             # kg (for the motor model only)
wheels:
  # Three omni wheels; wheel i sits at angle alpha_i = alpha0 + 120 deg * i on a circle of radius
  # `base_radius` and drives tangentially (counter-clockwise positive). See mobi_base.kinematics.
  names: [wheel_0, wheel_1, wheel_2]
  alpha0: 1.0471975511965976   # 60 deg: wheel_0 front-left, wheel_1 rear (180 deg), wheel_2 front-right
  base_radius: 0.25      # centre to wheel contact [m]
  radius: 0.05           # wheel radius [m]
  max_speed: 24.0        # motor limit [rad/s] (1.2 m/s at the rim)
  max_accel: 40.0        # motor limit [rad/s^2]
  encoder_ticks: 4096    # ticks per wheel revolution (after quadrature)
sonar:
  count: 12
  names: sonar_{k}       # sonar_k axis at k * 30 deg
  first_angle: 0.0
  mount_radius: 0.325
  mount_height: 0.60
  field_of_view: 0.5235987755982988   # 30 deg full cone
  min_range: 0.15
  max_range: 10.7
  rate_per_sensor: 10.0  # Hz
bumpers:
  count: 12
  names: bumper_{k}      # bumper_k centred at k * 30 deg
  # A nonregular dodecagon: bumper k spans [k*30 - half_span_k, k*30 + half_span_k] in angle,
  # alternating long (even k) and short (odd k) edges; vertices sit at circumradius.
  circumradius: 0.345
  half_span_even: 0.29670597283903605   # 17 deg
  half_span_odd: 0.2268928027592628     # 13 deg
  depth: 0.03            # bumper depth (compliant shell) [m]
  travel: 0.01           # switch travel before the tape switch closes [m]
cameras:
  names: [camera_left, camera_right]
  head_frame: pan_tilt
  head_height: 1.50      # pan/tilt axis above the floor [m]
  baseline: 0.30         # 2d [m]
  focal_length: 500.0    # f [px]
  width: 640
  height: 480
  pixel_noise: 2.0       # grey-level noise sigma
pan_tilt:
  joints: [pan, tilt]
  pan_limits: [-2.9670597283903604, 2.9670597283903604]   # +-170 deg
  tilt_limits: [-0.5235987755982988, 0.5235987755982988]  # +-30 deg
  max_speed: 1.5         # rad/s
  angle_sigma: 0.002     # rad, head encoder uncertainty
