# PX4's SIH multicopter (SITL airframe 10040 `sihsim_quadx`, SIH_VEHICLE_TYPE 0), as PX4's
# source defines it (PX4-Autopilot, src/modules/simulation/simulator_sih/):
# - sih_params.c: SIH_MASS 1.0 kg; SIH_IXX/IYY/IZZ 0.025/0.025/0.030 kg m^2 (cross terms 0);
#   SIH_T_MAX 5 N "maximum force delivered by one propeller"; SIH_Q_MAX 0.1 N m per propeller;
#   SIH_L_ROLL / SIH_L_PITCH 0.2 m ("half the distance between the left and right motors",
#   i.e. the rotors sit at (+-0.2, +-0.2) m); SIH_KDV 1.0 N s/m linear drag; SIH_KDW
#   0.025 N m s angular damping; SIH_T_TAU 0.05 s (the same values read back from the
#   running SITL with PARAM_REQUEST_LIST).
# - sih.cpp, read_motors(): u_i += dt / SIH_T_TAU * (actuator_output_i - u_i) (first-order
#   lag on the motor command); generate_force_and_torques(): thrust -SIH_T_MAX * sum(u_i),
#   roll L_ROLL T_MAX (-u0 + u1 + u2 - u3), pitch L_PITCH T_MAX (u0 - u1 + u2 - u3), yaw
#   Q_MAX (u0 + u1 - u2 - u3): thrust and torque LINEAR in the motor command (not squared).
# - airframe 10040 (ROMFS/px4fmu_common/init.d-posix/airframes/10040_sihsim_quadx): CA_ROTOR0
#   at (+1, +1) (front right), ROTOR1 (-1, -1) (rear left), ROTOR2 (+1, -1) (front left)
#   KM -0.05, ROTOR3 (-1, +1) (rear right) KM -0.05: PX4's quad X order, rotors 0/1 CCW and
#   2/3 CW seen from above, the same as our `quad_x` (allocation.LAYOUTS) and the signs of
#   SIH's yaw row. THR_MDL_FAC is 0 (not set by the airframe; PX4's default): the control
#   allocator's normalised per-motor thrust goes out unchanged (logged actuator_motors =
#   thrust + 0.707 roll - ... ; actuator_outputs = 1000 + 1000 u), so SIH's total thrust is
#   20 N x the normalised thrust of SET_ATTITUDE_TARGET, and the hover throttle is
#   1.0 * 9.80665 / 20 = 0.49 (PX4's MPC_THR_HOVER is left at its default 0.5).
# Our model is rotor thrust b w^2: w is a scale here, w^2 proportional to SIH's u, so
# b w_max^2 = SIH_T_MAX and c w_max^2 = SIH_Q_MAX; thrust_model_factor 0 makes the normalised
# thrust F / F_max linear in u, as PX4 + SIH map it.
name: px4-sih-quad
source: "PX4-Autopilot simulator_sih sih_params.c / sih.cpp, airframe 10040_sihsim_quadx"
mass_kg: 1.0                     # SIH_MASS
inertia_kg_m2: [0.025, 0.025, 0.030]  # SIH_IXX, SIH_IYY, SIH_IZZ
frame: quad_x                    # CA_ROTOR0..3 of 10040: PX4 quad X order and spin directions
arm_length_m: 0.28284            # hypot(SIH_L_ROLL, SIH_L_PITCH) = hypot(0.2, 0.2)
rotor_thrust_coeff: 5.0e-6       # b: b * 1000^2 = 5 N = SIH_T_MAX
rotor_drag_coeff: 1.0e-7         # c: c * 1000^2 = 0.1 N m = SIH_Q_MAX (c / b = 0.02 m)
rotor_speed_min_rad_s: 0.0       # armed idle is motor command 0 in this build (actuator_outputs 1000)
rotor_speed_max_rad_s: 1000.0    # a scale: u = (w / w_max)^2
motor_time_constant_s: 0.05      # SIH_T_TAU (first-order lag of the command)
thrust_model_factor: 0.0         # THR_MDL_FAC 0 and SIH linear in u: thrust ~ throttle
