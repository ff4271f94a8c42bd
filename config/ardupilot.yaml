# The default preset for ArduCopter on the paper's vehicle (`offboard demo --autopilot ardupilot`
# uses it). ArduCopter does not take body rates as they are: in GUIDED it integrates them into
# its own attitude target and holds that target with its attitude P (ATC_ANG_RLL_P 4.5 1/s;
# AC_AttitudeControl input_rate_bf_roll_pitch_yaw, then attitude_controller_run_quat). That loop
# adds to the `rates` output's own: on this heavy vehicle (J = 1.5 kg m^2, a slow rate loop) the
# default manifold (7.7 rad/s, attitude.manifold_bandwidth_rad_s) grew a 1.6 Hz roll/pitch
# oscillation in hover until the tilt failsafe (bundled ArduPilot flavour, 20 s demo); half of it
# (3.9 rad/s) flies the demo at 0.35 mm. The `attitude` output does not depend on it.
extends: default.yaml

position:
  m: [0.8, 0.8, 1.0]               # these, and the attitude keys below, kept as flown against the real
  n_hat0: [1.5, 1.5, 2.0]          #   ArduCopter (ardupilot-json.yaml extends this preset) and the
  stiffness: [1.0, 1.0, 1.0]       #   bundled ArduPilot flavour before the vehicle rule set them
  bias_gamma: [1.0, 1.0, 1.5]      #   (D19-D22, docs/vehicles.md); not flown again with the rule's
  approach_speed_m_s: null         #   values
  disturbance_observer: false

attitude:
  gamma1: 1.0
  gamma2: 3.0
  mu1: 3.0
  phi: 0.1
  dead_zone: 0.02
  rate_ff: filter
  desaturation: none               # as flown against the real firmware (D23 off)

mission:
  set_guid_options: true           # GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET.thrust is thrust
