# The paper's vehicle (Shevidi & Hashim 2024, Table 3): m = 3 kg, J = diag(1.5, 1.5, 3) kg m^2.
# The paper gives no rotor data; the rotor numbers below are ours, sized for a thrust-to-
# weight ratio of 2.5 (max thrust 73.6 N for a 29.4 N weight) on a 1.0 m arm (the radius of gyration of J is 0.7 m), with a drag
# to thrust ratio c/b = 0.016 m, typical of 10-13 inch propellers.
name: paper-3kg
source: "Shevidi & Hashim 2024, Table 3 (mass, inertia); rotor data chosen (see comment)"
mass_kg: 3.0
inertia_kg_m2: [1.5, 1.5, 3.0]
frame: quad_x
arm_length_m: 1.0
rotor_thrust_coeff: 1.84e-5        # b [N/(rad/s)^2]: 18.4 N per rotor at 1000 rad/s
rotor_drag_coeff: 2.944e-7         # c [N m/(rad/s)^2] = 0.016 m * b
rotor_speed_min_rad_s: 100.0       # idle
rotor_speed_max_rad_s: 1000.0
motor_time_constant_s: 0.02
thrust_model_factor: 1.0           # thrust ~ rotor speed^2, command ~ rotor speed
