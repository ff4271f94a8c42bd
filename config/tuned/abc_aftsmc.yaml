# abc_aftsmc gains found by `offboard tune` (study abc_aftsmc-9d7a7c2fb809): objective 0.2546 at trial 13, untuned 0.3058
# scenarios attitude_178deg, figure8_aggressive, force_3n, mass_inertia_130, noise_delay_10ms of scenarios.yaml; the same search again:
#   offboard tune --controller abc_aftsmc --scenarios attitude_178deg,figure8_aggressive,noise_delay_10ms,mass_inertia_130,force_3n --duration 15 --trials 15 --seed 0 --out config/tuned/abc_aftsmc.yaml
extends: ../default.yaml
attitude: {gamma1: 0.7097069416305835, gamma2: 6.400817796224392, mu1: 2.9833684113028838,
  lambda: 74.12726823606134, phi: 0.03601011577959875}
position:
  m: [0.830534611686194, 0.830534611686194, 1.3063894214711858]
  eta: [0.010399597920572871, 0.010399597920572871, 0.010399597920572871]
