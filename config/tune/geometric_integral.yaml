# Search space of `offboard tune --controller geometric_integral` (docs/tuning.md): factors on the
# vehicle-scaled gains of Lee et al. and the integral gains of Goodarzi, Lee & Lee (offboard/control/baselines/geometric.py); 1 keeps that scaling.
controller: geometric_integral
parameters:
  baselines.geometric.kx_scale: {low: 0.2, high: 5.0, log: true}
  baselines.geometric.kv_scale: {low: 0.2, high: 5.0, log: true}
  baselines.geometric.kR_scale: {low: 0.2, high: 5.0, log: true}
  baselines.geometric.kW_scale: {low: 0.2, high: 5.0, log: true}
