# Holybro X500-class quad as PX4's Gazebo (gz) model `x500` describes it:
# PX4-Autopilot Tools/simulation/gz/models/x500_base/model.sdf (mass, inertia, rotor
# positions at (+-0.174, +-0.174) m) and x500/model.sdf (MulticopterMotorModel:
# motorConstant 8.54858e-06, momentConstant 0.016, maxRotVelocity 1000 rad/s,
# timeConstantUp 0.0125 s, timeConstantDown 0.025 s).
name: x500
source: "PX4-Autopilot gz models x500_base/model.sdf and x500/model.sdf"
mass_kg: 2.0
inertia_kg_m2: [0.02166666666666667, 0.02166666666666667, 0.04]
frame: quad_x
arm_length_m: 0.2461            # hypot(0.174, 0.174)
rotor_thrust_coeff: 8.54858e-6  # motorConstant [N/(rad/s)^2]
rotor_drag_coeff: 1.36777e-7    # momentConstant * motorConstant [N m/(rad/s)^2]
rotor_speed_min_rad_s: 100.0    # idle while armed (ours: about 10 percent)
rotor_speed_max_rad_s: 1000.0   # maxRotVelocity
motor_time_constant_s: 0.019    # mean of timeConstantUp and timeConstantDown
thrust_model_factor: 1.0        # gz maps the actuator command linearly to rotor speed
