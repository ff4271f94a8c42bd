# The default preset on ArduPilot's own SITL quad (config/vehicles/ardupilot_sitl_quad.yaml),
# for `offboard fly` against `arducopter --model quad` and `offboard demo --autopilot ardupilot-sitl`.
# The vehicle is x500-sized in inertia (J about 0.023 kg m^2), so it takes the x500 preset's gains.
extends: x500.yaml
vehicle: vehicles/ardupilot_sitl_quad.yaml

controller:
  rate_hz: 100                     # SET_ATTITUDE_TARGET at 100 Hz; ArduCopter's loop runs at 400 Hz

position:
  # Across, the outer poles at w_p = 4 rad/s from one bandwidth (m = 0.75 w_p, n_hat0 = w_p,
  # stiffness 0.25 w_p^2, bias_gamma 0.625 w_p^2: poles -0.45 w_p and (-0.65 +- 0.78j) w_p), the
  # bandwidth the geometric PID row derives for this vehicle; vertically the gain rule's (w_p
  # 2.5). Flown on this SITL (`offboard demo --autopilot ardupilot-sitl`, one flight each):
  # 7.3 mm settled, against 15.5 mm with the rule's values across (w_p 2) and 27.5 mm with m
  # [1.2, 1.2, 1.0], n_hat0 [1.5, 1.5, 2.0], stiffness 1, bias_gamma [1.0, 1.0, 1.5] (the geometric
  # PID row: 10.9 mm, `offboard compare --autopilot ardupilot-sitl`). EKF3's estimate on this
  # SITL is smooth enough for it; on a vehicle with noisier telemetry, start from `offboard gains`.
  m: [3.0, 3.0, 1.88]
  n_hat0: [4.0, 4.0, 2.5]
  stiffness: [4.0, 4.0, 1.56]
  bias_gamma: [10.0, 10.0, 3.91]
  approach_speed_m_s: null
  disturbance_observer: false

attitude:
  mu1: 3.0                         # kept as flown against the real firmware (the gain rule now also
  phi: 0.1                         #   sets these, D19; not flown again with its values)
  dead_zone: 0.02
  rate_ff: filter
  desaturation: none               # as flown against the real firmware (D23 off)

mission:
  set_guid_options: true           # GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET.thrust is thrust
  hover_throttle_param: true       # MOT_THST_HOVER (learnt in flight by ArduCopter)

acceptance:
  # EKF3 resets its yaw once in flight, when the vehicle first climbs above 2.5 m ("EKF3 IMU0
  # MAG0 in-flight yaw alignment complete"; the paper trajectory passes 2.5 m at t = 22.5 s).
  # A fresh SITL started by hand has COMPASS_DEC 0 at its first yaw alignment, so the estimated
  # heading then jumps by about 1.4 deg (0.012) and the controller takes it out in 2 s. `offboard
  # demo --autopilot ardupilot-sitl` presets COMPASS_DEC of the home (docs/ardupilot-physics.md):
  # a step of 0.26 deg, 0.0023 at most; this bound is for the SITL started by hand.
  att_err_max_settled_max: 0.02
