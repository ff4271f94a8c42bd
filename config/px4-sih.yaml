# The x500 preset on PX4's SIH quad (config/vehicles/px4_sih_quad.yaml), for `offboard fly`
# against the real PX4 SITL (/work/shared/sitl/px4: PX4 v1.17 alpha, SIH, airframe 10040).
#
# What is different from x500.yaml, and why (measured against that SITL, see the px4-probe
# branch's report):
# - the vehicle: SIH's 1 kg quad with thrust LINEAR in the motor command (x500: 2 kg,
#   thrust quadratic). The hover throttle follows from it (9.8 / 20 N = 0.49); PX4's
#   MPC_THR_HOVER there is its untouched default 0.5, so it is not read.
# - the attitude loop of the `rates` output: PX4's default MC_ROLLRATE_P/I/D 0.15/0.2/0.003
#   on SIH (J = 0.025 kg m^2, 2.83 N m per unit of normalised roll torque, SIH_T_TAU 0.05 s)
#   give a rate loop with a 14.5 rad/s crossover; x500's manifold (7.7 rad/s) around it plus
#   10-30 ms of MAVLink round trip has about 45 deg of phase margin and amplified the
#   estimator's noise about 2x near 1.8 Hz (commanded roll rate +-0.2 rad/s rms, sign flip
#   6.5 times a second). gamma1/gamma2 1.2/3.5 give 4.5 rad/s (PX4's own MC_ROLL_P is 4).
# - the desired-rate filter at 15 rad/s (x500: 40): its derivative of q_d carried half of
#   that noise (q_d follows the EKF's velocity noise through the position loop).
# - 100 Hz: PX4 streams ATTITUDE_QUATERNION on a 4 ms grid and LOCAL_POSITION_NED at most
#   about 125 Hz; 250 Hz only repeats states on two shared cores.
# - safety.saturation_err_m 1.0 (default 0.3): SIH's drag (SIH_KDV 1 N s/m on 1 kg) and PX4's
#   EKF (its own position hold wanders 0.2-0.4 m here) put the vehicle 0.3 m off the track
#   within seconds of a take-off, which the default counts as saturation.
# - acceptance: PX4 itself, holding position in its own HOLD mode on this SITL, reaches a
#   position error of 0.07/0.15/0.06 m rms (x/y/z) and |vec q_e| up to 0.031 against its own
#   attitude setpoint (with EKF2_GYR_NOISE 0.1 and EKF2_ACC_NOISE 1.0; with PX4's defaults
#   0.24/0.32/0.10 m). The default preset's 0.05 m and 0.01 are bounds for the bundled
#   simulator without an estimator; these are the real autopilot's, with margin.
# Rig: the take-off from the ground climbs straight up first and holds the vehicle level
# with zero body rates until it has left the ground (mission.py); on this SITL it lifts off
# 0.6-1.6 s into TAKEOFF with at most 1.1 deg of tilt on the ground (before that climb-first
# take-off, 2 of 10 ground starts tilted to the 45 deg clamp on SIH's ground). PX4's EKF height
# drifts up to 0.3 m on the ground before arming; the take-off starts from where the estimate
# says the vehicle is. Run `fly --realtime 20` on a shared machine, and give PX4
# EKF2_GYR_NOISE 0.1 / EKF2_ACC_NOISE 1.0 (tools/px4_sih/README.md; `offboard demo
# --autopilot px4-sitl` sets both).
extends: x500.yaml
vehicle: vehicles/px4_sih_quad.yaml

controller:
  rate_hz: 100

position:
  m: [0.8, 0.8, 1.0]               # kept as flown against PX4 SIH; the vehicle rule (gains: auto,
                                   #   `offboard gains --config config/px4-sih.yaml`) would give 0.61
  n_hat0: [1.5, 1.5, 2.0]          # these, and the attitude keys below, kept as flown against the real
  stiffness: [1.0, 1.0, 1.0]       #   firmware (docs/vehicles.md: the rule now also sets them, D19-D21;
  bias_gamma: [1.0, 1.0, 1.5]      #   this preset was not flown again with the rule's values)
  approach_speed_m_s: null
  disturbance_observer: false
attitude:
  mu1: 3.0                         # kept as flown; the rule would give 6.05 for SIH's 50 ms motors
  phi: 0.1                         # kept as flown (see position)
  dead_zone: 0.02
  rate_ff: filter
  desaturation: none               # as flown against the real firmware (D23 off)
  gamma1: 1.2                      # manifold bandwidth 4.5 rad/s (attitude.manifold_bandwidth_rad_s)
  gamma2: 3.5
  filter_wn_rad_s: 15.0

safety:
  saturation_err_m: 1.0

acceptance:
  pos_rmse_settled_m_max: 0.35
  att_err_max_settled_max: 0.05

sim:
  drag_linear_n_s_m: [1.0, 1.0, 1.0]   # SIH_KDV: -1 N s/m x velocity (sih.cpp generate_force_and_torques)
