# Search space of `offboard tune --controller indi` (docs/tuning.md): factors on the
# vehicle-scaled gains of the INDI baseline (offboard/control/baselines/indi.py; 1 keeps that scaling)
# and the cut-offs of its two filter pairs (held at a quarter of the loop rate at most).
controller: indi
parameters:
  baselines.indi.pos_p_scale: {low: 0.2, high: 5.0, log: true}
  baselines.indi.pos_d_scale: {low: 0.2, high: 5.0, log: true}
  baselines.indi.att_p_scale: {low: 0.2, high: 5.0, log: true}
  baselines.indi.rate_p_scale: {low: 0.2, high: 5.0, log: true}
  baselines.indi.filter_hz: {low: 2.0, high: 50.0, log: true}
  baselines.indi.accel_filter_hz: {low: 0.5, high: 20.0, log: true}
