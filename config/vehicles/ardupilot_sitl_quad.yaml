# ArduPilot's built-in SITL multicopter (`arducopter --model quad`), as its source defines it:
# libraries/SITL/SIM_Frame.h, struct Model defaults: mass 3.0 kg, diagonal_size 0.35 m,
#   hoverThrOut 0.39 (throttle output at hover), propExpo 0.65, spin_min 0.15, spin_max 0.95;
# libraries/SITL/SIM_Frame.cpp, Frame::init: no moment_inertia given, so
#   Ixx = Iyy = mass * 0.25 * (diagonal_size / 2)^2, Izz = mass * 0.5 * (diagonal_size / 2)^2;
#   "quad" is quad_plus_motors (motor 1 at +90 deg, 2 at -90, 3 at 0, 4 at 180);
# Tools/autotest/default_params/copter.parm: FRAME_CLASS 1, FRAME_TYPE 0 (plus),
#   MOT_THST_HOVER 0.39, MOT_THST_EXPO 0.65.
# The motor model scales each rotor so that the vehicle hovers at hoverThrOut with the
# throttle linearised by MOT_THST_EXPO: full thrust is weight / 0.39 = 75.4 N (18.9 N a rotor).
# Rotor speed and drag are not modelled as ours are; the speeds below are a scale (any
# b * w_max^2 = 18.9 N fits), the drag ratio c/b = 0.016 m is ours.
name: ardupilot-sitl-quad
source: "ArduPilot libraries/SITL/SIM_Frame.h and SIM_Frame.cpp (default model, quad = plus frame)"
mass_kg: 3.0
inertia_kg_m2: [0.02296875, 0.02296875, 0.0459375]
frame: quad_plus
arm_length_m: 0.175                # diagonal_size / 2
rotor_thrust_coeff: 1.8857e-5      # b [N/(rad/s)^2]: 18.86 N per rotor at 1000 rad/s
rotor_drag_coeff: 3.017e-7         # c = 0.016 m * b (ours)
rotor_speed_min_rad_s: 100.0
rotor_speed_max_rad_s: 1000.0
motor_time_constant_s: 0.02
thrust_model_factor: 0.0           # ArduPilot linearises thrust (MOT_THST_EXPO): thrust ~ throttle
hover_throttle: 0.39               # MOT_THST_HOVER of copter.parm
