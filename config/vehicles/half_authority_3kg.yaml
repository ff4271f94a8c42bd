# The paper's rigid body (m = 3 kg, J = diag(1.5, 1.5, 3) kg m^2) on half the arm of
# paper_3kg: 0.5 m arms, the same rotor thrust coefficient, rotors 0..1200 rad/s with a 20 ms
# lag. At hover (7.35 N per rotor) the roll/pitch torque the rotors can add is
# 4 x 7.35 N x 0.5 m / sqrt(2) = 10.4 N m, about half of paper_3kg's 20.3 N m, while
# thrust/weight is 3.6. A stress case for gains tuned on paper_3kg (see docs/vehicles.md).
name: half-authority-3kg
source: "Shevidi & Hashim 2024, Table 3 (mass, inertia); arm and rotor data chosen (see comment)"
mass_kg: 3.0
inertia_kg_m2: [1.5, 1.5, 3.0]
frame: quad_x
arm_length_m: 0.5
rotor_thrust_coeff: 1.84e-5        # b [N/(rad/s)^2]
rotor_drag_coeff: 9.2e-7           # c = 0.05 m * b
rotor_speed_min_rad_s: 0.0
rotor_speed_max_rad_s: 1200.0
motor_time_constant_s: 0.02
thrust_model_factor: 1.0
