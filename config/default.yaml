# Practical defaults: the paper's laws with the documented extensions on (docs/control.md):
# exact backstepping law (D5 option), adaptive bias (D11), thrust projection (D13), C1 switch
# (D6), tanh boundary layer (D7), clamps and dead zones (D8), rotor limits and motor lag.
extends: paper.yaml

controller:
  rate_hz: 250
  output: rates                    # for `fly`; `simulate` applies the torque in-process

position:
  law: backstepping                # D5: the exact backstepping law, stable for all gains
  gains: auto                      # D17, D18, D20: m, n_hat0, stiffness, bias_gamma and the approach
                                   #   speed from the vehicle (docs/vehicles.md); on paper_3kg across:
                                   #   m 1.5, n_hat0 2, stiffness 1, bias_gamma 2.5, approach 1.4 m/s
  n_max: 20.0                      # D8
  dead_zone_m_s: 0.02              # D8
  bias_enabled: true               # D11
  bias_max_m_s2: 3.0
  disturbance_observer: true       # D22: the velocity observer's disturbance cancelled in the law
  tilt_max_deg: 45.0
  thrust_min_n: 1.0
  thrust_projection: true          # D13
  anti_windup: true                # D14: n_hat held while tilt/thrust/rotors saturate
  leak_1_s: 0.1                    # D15: n_hat decays back to n_hat0 (docs/control.md)

attitude:
  delta: smooth                    # D6
  gains: auto                      # D17, D19: gamma1, gamma2, eps, mu1, phi, the dead zone, K_max,
                                   #   yaw_gain_scale and the D16 limits from the vehicle and the loop
                                   #   rate (docs/vehicles.md); on paper_3kg at 250 Hz: gamma1 2,
                                   #   gamma2 6, eps 0.1, mu1 14.9, phi 0.99, K_max 10, yaw scale 0.2
  switch: tanh                     # D7
  K_hat0: [0.5, 0.5, 0.5]
  anti_windup: true                # D14: K_hat held while the rotors saturate
  leak_1_s: 0.5                    # D15: K_hat decays back to K_hat0 (docs/control.md)
  desaturation: priority           # D23: torque output: the wrench sent is one the rotors can make
  rate_ff: model                   # D12, D21: w_d from the law's own derivative along the model (docs/control.md)

sim:
  initial:                         # level on the ground at the origin, 5.7 m from the reference's
    rpy_deg: [0.0, 0.0, 0.0]       #   start (the paper preset adds a 30 degree roll in the air)
  motors: true                     # rotor speeds, lag and limits
  ground: true
  settle_time_s: 20
  param_variation:                 # the paper's time-varying mass and inertia, as fractions of
    relative: true                 #   the vehicle's own (on paper_3kg: the paper's amplitudes)

acceptance:
  pos_rmse_settled_m_max: 0.05
  att_err_max_settled_max: 0.01
