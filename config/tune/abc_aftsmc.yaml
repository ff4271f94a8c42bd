# Search space of `offboard tune --controller abc_aftsmc` (docs/tuning.md): config key ->
# range; log: true searches the logarithm. The preset's own values (config/default.yaml) are
# inside every range, so the untuned controller is the first trial.
controller: abc_aftsmc
parameters:
  position.m[0,1]: {low: 0.2, high: 3.0, log: true}       # backstepping gains m_x = m_y [1/s]
  position.m[2]: {low: 0.2, high: 3.0, log: true}         # m_z [1/s]
  position.eta[0,1,2]: {low: 0.001, high: 1.0, log: true} # adaptation rate of n_hat
  attitude.gamma1: {low: 0.5, high: 10.0, log: true}      # sliding surface, linear term
  attitude.gamma2: {low: 1.0, high: 40.0, log: true}      # sliding surface, terminal term
  attitude.mu1: {low: 0.5, high: 20.0, log: true}         # reaching law rate
  attitude.lambda: {low: 1.0, high: 100.0, log: true}     # K_hat adaptation rate
  attitude.phi: {low: 0.05, high: 3.0, log: true}         # tanh boundary layer
