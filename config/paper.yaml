# The paper's scenario and laws (Shevidi & Hashim 2024, Table 3 and Section VI), as written
# in docs/control.md. Values the paper leaves open are marked "chosen".
gravity_m_s2: 9.8                  # Table 3
vehicle: vehicles/paper_3kg.yaml

controller:
  rate_hz: 1000                    # chosen: the paper simulates in continuous time; 1 kHz = physics
  output: torque

position:
  law: paper                       # Implementation Step 4 (D5)
  m: [0.3, 0.5, 0.6]               # Table 3 m_xp, m_yp, m_zp
  eta: [0.01, 0.01, 0.01]          # Table 3 eta_1..3
  n_hat0: [1.0, 1.0, 1.0]          # chosen
  n_max: 1000.0                    # D8 clamp, wide
  dead_zone_m_s: 0.0
  bias_enabled: false              # D11 off: the paper has no bias term
  tilt_max_deg: 80.0               # chosen, wide
  thrust_min_n: 0.1
  thrust_projection: false         # D13 off: the paper commands |f|
  leak_1_s: 0.0                    # D15 off

attitude:
  gamma1: 10.0                     # Table 3
  gamma2: 30.0                     # Table 3
  gamma3: 1.0                      # Table 3
  n: 3                             # Table 3
  l: 5                             # Table 3
  lambda: 30.0                     # Table 3
  mu1: 5.0                         # chosen
  eps: 0.01                        # chosen
  delta: paper                     # the paper's switch (D6)
  switch: tanh                     # Step 11
  phi: 0.1                         # chosen
  K_hat0: [0.1, 0.1, 0.1]          # chosen
  K_max: 1000.0                    # D8 clamp, wide
  dead_zone: 0.0                   # no dead zone in the paper
  leak_1_s: 0.0                    # D15 off: the paper's gains only grow
  rate_ff: filter                  # D12
  filter_wn_rad_s: 40.0            # chosen
  filter_zeta: 1.0

trajectory:
  type: paper                      # x = 4 cos(0.1 t), y = 4 cos(0.2 t), z = -(t/15 + 1)

sim:
  physics_rate_hz: 1000
  duration_s: 60
  settle_time_s: 20                # chosen: the paper's gains are slow (m_xp = 0.3 1/s)
  att_settle_time_s: 5
  seed: 0
  initial:                         # chosen: "significant initialization errors"
    pos_ned_m: [0.0, 0.0, 0.0]     # 5.7 m from the reference's start (4, 4, -1)
    rpy_deg: [30.0, 0.0, 0.0]
  param_variation:                 # Section VI, on m, Ixx, Iyy, Izz
    enabled: true
    scale: 1.0
    mapping: [mass, ixx, iyy, izz]
  motors: false                    # the paper applies F and tau directly
  ground: false                    # the paper has no ground

acceptance:
  pos_rmse_settled_m_max: 0.5
  att_err_max_settled_max: 0.001
  reach_threshold: 0.01
