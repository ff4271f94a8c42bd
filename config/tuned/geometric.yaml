# geometric gains found by `offboard tune` (study geometric-ceeee80dc4e4): objective 13.69 at trial 9, untuned 22.37
# scenarios attitude_178deg, figure8_aggressive, force_3n, mass_inertia_130, noise_delay_10ms of scenarios.yaml; the same search again:
#   offboard tune --controller geometric --scenarios attitude_178deg,figure8_aggressive,noise_delay_10ms,mass_inertia_130,force_3n --duration 15 --trials 15 --seed 0 --out config/tuned/geometric.yaml
extends: ../default.yaml
baselines:
  geometric: {kx_scale: 0.6046423822281676, kv_scale: 2.3158031588513555, kR_scale: 1.8462384393065565,
    kW_scale: 1.6909032597878406}
