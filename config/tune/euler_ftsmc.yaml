# Search space of `offboard tune --controller euler_ftsmc` (docs/tuning.md). The Euler FTSMC
# reads the shared position keys and maps attitude keys to its own gains
# (offboard/control/baselines/euler_ftsmc.py): alpha = gamma1 / 3, beta = gamma2 / (1.5 2^r), k1 = mu1,
# k2 = max(K_hat0) / 1.5.
controller: euler_ftsmc
parameters:
  position.m[0,1]: {low: 0.2, high: 3.0, log: true}
  position.m[2]: {low: 0.2, high: 3.0, log: true}
  position.eta[0,1,2]: {low: 0.001, high: 1.0, log: true}
  attitude.gamma1: {low: 0.5, high: 10.0, log: true}      # alpha = gamma1 / 3
  attitude.gamma2: {low: 1.0, high: 40.0, log: true}      # beta
  attitude.mu1: {low: 0.5, high: 20.0, log: true}         # k1
  attitude.K_hat0[0,1,2]: {low: 0.05, high: 5.0, log: true}  # k2 = K_hat0 / 1.5
