# The default preset on an X500-class airframe (config/vehicles/x500.yaml). The attitude
# gains of Table 3 suit this vehicle's torque authority (about 60 rad/s^2 in roll).
extends: default.yaml
vehicle: vehicles/x500.yaml

attitude:
  gamma1: 10.0
  gamma2: 30.0
  mu1: 5.0
  yaw_gain_scale: 0.5
  K_max: 5.0

sim:
  param_variation:
    scale: 0.1                  # the paper's amplitudes (up to 0.04 kg m^2) exceed this J itself
