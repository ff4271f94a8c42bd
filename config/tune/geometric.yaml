# Search space of `offboard tune --controller geometric` (docs/tuning.md): factors on the
# vehicle-scaled gains of Lee et al. (offboard/control/geometric.py); 1 keeps that scaling.
controller: geometric
parameters:
  geometric.kx_scale: {low: 0.2, high: 5.0, log: true}
  geometric.kv_scale: {low: 0.2, high: 5.0, log: true}
  geometric.kR_scale: {low: 0.2, high: 5.0, log: true}
  geometric.kW_scale: {low: 0.2, high: 5.0, log: true}
