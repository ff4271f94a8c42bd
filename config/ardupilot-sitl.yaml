# The default preset on ArduPilot's own SITL quad (config/vehicles/ardupilot_sitl_quad.yaml),
# for `offboard fly` against `arducopter --model quad` and `offboard demo --autopilot ardupilot-sitl`.
# The vehicle is x500-sized in inertia (J about 0.023 kg m^2), so it takes the x500 preset's gains.
extends: x500.yaml
vehicle: vehicles/ardupilot_sitl_quad.yaml

controller:
  rate_hz: 100                     # SET_ATTITUDE_TARGET at 100 Hz; ArduCopter's loop runs at 400 Hz

position:
  m: [1.2, 1.2, 1.0]               # stiffer across: SITL's rotors have momentum drag proportional to
                                   #   airspeed (SIM_Frame mdrag_coef 0.2, about 0.25 m/s^2 per m/s on
                                   #   this vehicle), which the constant bias (D11) cannot cancel;
                                   #   the x500 preset's 0.8 left 53 mm against 26 mm with 1.2
  n_hat0: [1.5, 1.5, 2.0]          # these, and the attitude keys below, kept as flown against the real
  stiffness: [1.0, 1.0, 1.0]       #   firmware (docs/vehicles.md: the rule now also sets them, D19-D21;
  bias_gamma: [1.0, 1.0, 1.5]      #   this preset was not flown again with the rule's values)
  approach_speed_m_s: null
  disturbance_observer: false

attitude:
  mu1: 3.0                         # kept as flown (see position)
  phi: 0.1                         # kept as flown (see position)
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
