# The default preset on an X500-class airframe (config/vehicles/x500.yaml). The vehicle has
# the torque authority for Table 3's attitude gains (about 60 rad/s^2 in roll), but with the
# `rates` output (what PX4 users fly) their manifold asks for an attitude bandwidth of about
# 38 rad/s, three times a PX4-tuned rate loop's: the bundled vehicle oscillated by +-13 deg.
# The default preset's gamma1/gamma2/mu1 (bandwidth 7.7 rad/s) fly it at 1.1 mm in the demo
# (rates) and 0.17 mm in `simulate` (Table 3's: 0.27 mm); tests/core/test_config.py checks this.
extends: default.yaml
vehicle: vehicles/x500.yaml

attitude:
  yaw_gain_scale: 0.5
  K_max: 5.0

sim:
  param_variation:
    scale: 0.1                  # the paper's amplitudes (up to 0.04 kg m^2) exceed this J itself
    relative: false             # (the figures of this preset were flown with absolute amplitudes)
