# geometric_integral gains found by `offboard tune` (study geometric_integral-e925acbe3d15): objective 20.3 at trial 10, untuned 20.36
# scenarios attitude_178deg, figure8_aggressive, force_3n, mass_inertia_130, noise_delay_10ms of scenarios.yaml; the same search again:
#   offboard tune --controller geometric_integral --scenarios attitude_178deg,figure8_aggressive,noise_delay_10ms,mass_inertia_130,force_3n --duration 15 --trials 15 --seed 0 --out config/tuned/geometric_integral.yaml
extends: ../default.yaml
baselines:
  geometric: {kx_scale: 1.049723375120399, kv_scale: 1.1669352746043977, kR_scale: 0.7943792584899166,
    kW_scale: 1.7574677507640066}
