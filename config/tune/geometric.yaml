# Search space of `offboard tune --controller geometric` (docs/tuning.md): factors on the
# vehicle-scaled gains of Lee et al. (offboard/control/baselines/geometric.py); 1 keeps that scaling.
controller: geometric
parameters:
  baselines.geometric.kx_scale: {low: 0.2, high: 5.0, log: true}
  baselines.geometric.kv_scale: {low: 0.2, high: 5.0, log: true}
  baselines.geometric.kR_scale: {low: 0.2, high: 5.0, log: true}
  baselines.geometric.kW_scale: {low: 0.2, high: 5.0, log: true}
