# Search space of `offboard tune --controller px4_cascade` (docs/tuning.md): PX4's own
# parameters (the preset's px4 section, PX4's defaults inside every range); a+b sets one
# value on both keys (roll and pitch alike, as PX4's airframes usually do).
controller: px4_cascade
parameters:
  px4.mpc_xy_p: {low: 0.3, high: 3.0, log: true}
  px4.mpc_z_p: {low: 0.3, high: 3.0, log: true}
  px4.mpc_xy_vel_p_acc: {low: 0.5, high: 6.0, log: true}
  px4.mpc_xy_vel_i_acc: {low: 0.05, high: 3.0, log: true}
  px4.mpc_xy_vel_d_acc: {low: 0.02, high: 1.0, log: true}
  px4.mpc_z_vel_p_acc: {low: 1.0, high: 12.0, log: true}
  px4.mc_roll_p+px4.mc_pitch_p: {low: 2.0, high: 15.0, log: true}
  px4.mc_rollrate_p+px4.mc_pitchrate_p: {low: 0.05, high: 0.6, log: true}
  px4.mc_rollrate_d+px4.mc_pitchrate_d: {low: 0.0005, high: 0.015, log: true}
