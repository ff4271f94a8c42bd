# An 8 kg heavy-lift quad (1.1 m motor-to-motor diagonal, 28-30 inch propellers on 12S),
# representative numbers, not one measured aircraft: thrust/weight 2 (157 N, 39 N per rotor
# at 600 rad/s: b = 39.2 / 600^2 = 1.09e-4 N/(rad/s)^2), drag/thrust c/b = 0.03 m (large
# slow propellers), J = diag(0.35, 0.35, 0.6) kg m^2 (four 0.5 kg motor+propeller masses at
# 0.55 m plus a 5 kg body), and slow motors: a 60 ms first-order lag of rotor speed.
name: heavy-8kg
source: "chosen, heavy-lift class (see comment)"
mass_kg: 8.0
inertia_kg_m2: [0.35, 0.35, 0.6]
frame: quad_x
arm_length_m: 0.55
rotor_thrust_coeff: 1.09e-4        # b [N/(rad/s)^2]
rotor_drag_coeff: 3.27e-6          # c = 0.03 m * b
rotor_speed_min_rad_s: 60.0
rotor_speed_max_rad_s: 600.0
motor_time_constant_s: 0.06
thrust_model_factor: 1.0
