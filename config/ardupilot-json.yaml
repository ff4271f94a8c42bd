# The paper's vehicle behind ArduPilot's own firmware: `offboard demo --autopilot ardupilot-sitl
# --physics bundled` (docs/ardupilot-physics.md). The plant is the bundled model
# (sim-vehicle --physics-for ardupilot), the firmware the real ArduCopter with the parameters
# derived for this vehicle (config/ardupilot/paper_3kg.parm); the controller is the preset for
# ArduCopter on this vehicle. The demo adds, for the controller only, a linear thrust curve
# anchored at MOT_THST_HOVER (ArduCopter linearises its throttle with MOT_THST_EXPO).
extends: ardupilot.yaml

mission:
  set_guid_options: true           # GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET.thrust is thrust
  hover_throttle_param: true       # MOT_THST_HOVER (learnt in flight by ArduCopter)

