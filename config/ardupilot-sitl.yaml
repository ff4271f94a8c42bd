# The default preset on ArduPilot's own SITL quad (config/vehicles/ardupilot_sitl_quad.yaml),
# for `offboard fly` against `arducopter --model quad` and `offboard demo --autopilot ardupilot-sitl`.
# The vehicle is x500-sized in inertia (J about 0.023 kg m^2), so it takes the x500 preset's gains.
extends: x500.yaml
vehicle: vehicles/ardupilot_sitl_quad.yaml

controller:
  rate_hz: 100                     # SET_ATTITUDE_TARGET at 100 Hz; ArduCopter's loop runs at 400 Hz

mission:
  set_guid_options: true           # GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET.thrust is thrust
  hover_throttle_param: true       # MOT_THST_HOVER (learnt in flight by ArduCopter)
