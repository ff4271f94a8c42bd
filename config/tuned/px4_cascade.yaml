# px4_cascade gains found by `offboard tune` (study px4_cascade-5b1ce6864cca): objective 2.304 at trial 0, untuned 2.304
# scenarios attitude_178deg, figure8_aggressive, force_3n, mass_inertia_130, noise_delay_10ms of scenarios.yaml; the same search again:
#   offboard tune --controller px4_cascade --scenarios attitude_178deg,figure8_aggressive,noise_delay_10ms,mass_inertia_130,force_3n --duration 15 --trials 15 --seed 0 --out config/tuned/px4_cascade.yaml
extends: ../default.yaml
baselines:
  px4:
    mpc_xy_p: 0.95
    mpc_z_p: 1.0
    mpc_xy_vel_p_acc: 1.8
    mpc_xy_vel_i_acc: 0.4
    mpc_xy_vel_d_acc: 0.2
    mpc_z_vel_p_acc: 4.0
    mc_att_p: [6.5, 6.5, 2.8]
    mc_rate_p: [0.15, 0.15, 0.2]
    mc_rate_d: [0.003, 0.003, 0.0]
