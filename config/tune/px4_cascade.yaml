# Search space of `offboard tune --controller px4_cascade` (docs/tuning.md): PX4's own
# parameters (the preset's baselines.px4 section, PX4's defaults inside every range);
# key[0,1] sets the roll and pitch entries of a vector alike, as PX4's airframes usually do.
controller: px4_cascade
parameters:
  baselines.px4.mpc_xy_p: {low: 0.3, high: 3.0, log: true}
  baselines.px4.mpc_z_p: {low: 0.3, high: 3.0, log: true}
  baselines.px4.mpc_xy_vel_p_acc: {low: 0.5, high: 6.0, log: true}
  baselines.px4.mpc_xy_vel_i_acc: {low: 0.05, high: 3.0, log: true}
  baselines.px4.mpc_xy_vel_d_acc: {low: 0.02, high: 1.0, log: true}
  baselines.px4.mpc_z_vel_p_acc: {low: 1.0, high: 12.0, log: true}
  baselines.px4.mc_att_p[0,1]: {low: 2.0, high: 15.0, log: true}
  baselines.px4.mc_rate_p[0,1]: {low: 0.05, high: 1.0, log: true}
  baselines.px4.mc_rate_d[0,1]: {low: 0.0005, high: 0.03, log: true}
