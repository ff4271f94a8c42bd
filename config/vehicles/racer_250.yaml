# A 0.6 kg 250-size racing quad (250 mm motor-to-motor diagonal, 5 inch propellers, 2205
# 2300 kV motors on 4S). Representative numbers, not one measured aircraft:
# - thrust: bench tables of 2205/2206 2300-2400 kV motors with 5 inch tri-blades on 4S
#   (Miniquad Test Bench, miniquadtestbench.com) give about 0.9 kg (9 N) per motor at
#   about 30 000 rpm (3140 rad/s): b = 9 N / 3140^2 = 9.1e-7 N/(rad/s)^2, thrust/weight 6;
# - drag/thrust ratio c/b = 0.012 m, typical of 5 inch propellers;
# - inertia: a 0.6 kg X frame with the battery on top, J = diag(2.5, 2.5, 4.5) e-3 kg m^2,
#   the order of the identified inertia of 0.6-0.8 kg 5 inch racers (Foehn et al. 2022,
#   "Agilicious", Science Robotics 7(67): J = diag(2.5, 2.1, 4.3) e-3 kg m^2 at 0.75 kg);
# - motor time constant 20 ms (small outrunners with 5 inch propellers: 15-30 ms).
name: racer-250
source: "Miniquad Test Bench 2205 2300 kV + 5 inch on 4S (thrust, rpm); Foehn et al. 2022 Agilicious (inertia order); see comment"
mass_kg: 0.6
inertia_kg_m2: [0.0025, 0.0025, 0.0045]
frame: quad_x
arm_length_m: 0.125                # 250 mm diagonal / 2
rotor_thrust_coeff: 9.1e-7         # b [N/(rad/s)^2]: 9 N at 3140 rad/s
rotor_drag_coeff: 1.092e-8         # c = 0.012 m * b
rotor_speed_min_rad_s: 300.0       # idle (about 10 percent)
rotor_speed_max_rad_s: 3140.0
motor_time_constant_s: 0.02
thrust_model_factor: 1.0
