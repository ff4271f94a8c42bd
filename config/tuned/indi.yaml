# indi gains found by `offboard tune` (study indi-5d88eb399a64): objective 0.05072 at trial 0, untuned 0.05072
# scenarios attitude_178deg, figure8_aggressive, force_3n, mass_inertia_130, noise_delay_10ms of scenarios.yaml; the same search again:
#   offboard tune --controller indi --scenarios attitude_178deg,figure8_aggressive,noise_delay_10ms,mass_inertia_130,force_3n --duration 15 --trials 15 --seed 0 --out config/tuned/indi.yaml
extends: ../default.yaml
baselines:
  indi: {pos_p_scale: 1.0, pos_d_scale: 1.0, att_p_scale: 1.0, rate_p_scale: 1.0,
    filter_hz: 10.0, accel_filter_hz: 3.0}
