# euler_ftsmc gains found by `offboard tune` (study euler_ftsmc-93d0247a784d): objective 0.6486 at trial 0, untuned 0.6486
# scenarios attitude_178deg, figure8_aggressive, force_3n, mass_inertia_130, noise_delay_10ms of scenarios.yaml; the same search again:
#   offboard tune --controller euler_ftsmc --scenarios attitude_178deg,figure8_aggressive,noise_delay_10ms,mass_inertia_130,force_3n --duration 15 --trials 15 --seed 0 --out config/tuned/euler_ftsmc.yaml
extends: ../default.yaml
attitude:
  gamma1: 2.0
  gamma2: 6.0
  mu1: 3.0
  K_hat0: [0.5, 0.5, 0.5]
position:
  m: [0.8, 0.8, 1.0]
  eta: [0.01, 0.01, 0.01]
