# Scenario set of `offboard compare`. Each scenario is a name and a list of `--set`
# overrides on the base preset; every controller flies every scenario with the same config,
# hence the same seed (sim.seed) and the same sensor noise sequence.
#
#   base:         preset the overrides apply to (relative to this file)
#   set:          overrides applied to every scenario, before the scenario's own
#   duration_s:   default length of a scenario [s]; a scenario may set its own
#   failure:      thresholds of the failure column
#     divergence_m:      position error above this after settle_time_s -> "divergence"
#     attitude_deg:      attitude scenarios: error above this after judge_after_s -> "divergence"
#     crash_speed_m_s:   touching the ground faster than this -> "crash"
#   reach:        the reaching time is when the error enters and stays within
#     pos_m / att_deg    (position / attitude scenarios)
#
# Durations are shortened where the scenario's point is made early (say so in the table):
# the paper, disturbance, mass and offset scenarios keep the paper's 60 s.
base: default.yaml
# Each controller's gains from one equal-budget search (`offboard tune`, the same scenarios,
# trials and seed for every controller; docs/tuning.md). Ours flies its gain rule untuned
# (docs/vehicles.md): the base preset. `compare --untuned` flies the base for every controller.
presets:
  abc_aftsmc: default.yaml
  euler_ftsmc: tuned/euler_ftsmc.yaml
  px4_cascade: tuned/px4_cascade.yaml
  geometric: tuned/geometric.yaml
  geometric_integral: tuned/geometric_integral.yaml
  indi: tuned/indi.yaml
# Start airborne, 1 m above the origin: 5.7 m from the reference's start (4, 4, -1) as in the
# paper, level. The preset's own start is on the ground (z = 0), where
# the ground holds the vehicle's attitude while every controller's integrators and adaptive
# gains wind up (PX4 resets its integrators while its land detector says landed; none of these
# controllers has one): with +30 % mass the PX4 cascade's saturated rate integrator then keeps
# the rotors from lifting the vehicle at all. `paper_ground_start` keeps the preset's start.
set: ["sim.initial.pos_ned_m=[0, 0, -1]"]
duration_s: 40
failure:
  divergence_m: 5.0
  attitude_deg: 30.0
  crash_speed_m_s: 2.0
reach:
  pos_m: 0.1
  att_deg: 5.0

scenarios:
  - name: paper
    duration_s: 60
    set: []

  - name: paper_ground_start             # the preset exactly: on the ground at the origin
    duration_s: 60
    set: ["sim.initial.pos_ned_m=[0, 0, 0]"]

  - name: offset_3m                      # airborne, 3 m north of the reference's start (4, 4, -1)
    duration_s: 60
    set: ["sim.initial.pos_ned_m=[1.0, 4.0, -1.0]", "sim.initial.rpy_deg=[0, 0, 0]"]

  - name: attitude_178deg                # 178 deg roll error, hovering 50 m up
    duration_s: 15
    set: ["trajectory.type=hover", "trajectory.center_ned_m=[0, 0, -50]",
          "sim.initial.pos_ned_m=[0, 0, -50]", "sim.initial.rpy_deg=[178, 0, 0]",
          "sim.settle_time_s=10", "sim.att_settle_time_s=5"]

  - name: figure8_aggressive             # A = 4 m, 6.5 s per eight: up to 7.7 m/s^2, 38 deg tilt (limit 45)
    duration_s: 30
    set: ["trajectory.type=figure8", "trajectory.center_ned_m=[0, 0, -5]", "trajectory.radius_m=4.0",
          "trajectory.period_s=6.5", "trajectory.ramp_s=3.0", "sim.initial.pos_ned_m=[0, 0, -5]",
          "sim.initial.rpy_deg=[0, 0, 0]", "sim.settle_time_s=10"]

  - name: flip_pitch_yaw                 # attitude only: 360 deg about pitch at 180 deg/s, heading 30 deg/s
    duration_s: 6
    judge_after_s: 4.0
    set: ["sim.attitude_reference.enabled=true", "sim.attitude_reference.rate_deg_s=180",
          "sim.attitude_reference.yaw_rate_deg_s=30", "sim.initial.pos_ned_m=[0, 0, -50]",
          "sim.initial.rpy_deg=[0, 0, 0]", "sim.ground=false", "sim.att_settle_time_s=4"]

  - name: flip_pure_pitch                # the same flip without the heading change
    duration_s: 6
    judge_after_s: 4.0
    set: ["sim.attitude_reference.enabled=true", "sim.attitude_reference.rate_deg_s=180",
          "sim.initial.pos_ned_m=[0, 0, -50]", "sim.initial.rpy_deg=[0, 0, 0]", "sim.ground=false",
          "sim.att_settle_time_s=4"]

  - name: force_3n                       # constant 3 N lateral (north) force on the plant
    duration_s: 60
    set: ["sim.force_disturbance_ned_n=[3.0, 0.0, 0.0]"]

  - name: mass_inertia_130               # +30 % mass and inertia on the plant only
    duration_s: 60
    set: ["sim.plant_mass_scale=1.3", "sim.plant_inertia_scale=1.3"]

  - name: rotor_saturation               # rotor limit 820 rad/s: thrust/weight 1.65 instead of 2.5
    set: ["vehicle.rotor_speed_max_rad_s=820"]

  - name: wind_gusts                     # 2 m/s mean wind, +-3 m/s gusts (4 s period), drag 0.3 N s/m
    set: ["sim.wind_ned_m_s=[2.0, 0.0, 0.0]", "sim.gust_amplitude_m_s=[3.0, 2.0, 0.5]",
          "sim.gust_period_s=4.0", "sim.drag_linear_n_s_m=[0.3, 0.3, 0.3]"]

  - name: noise_delay_10ms               # sensor noise (1 cm, 2 cm/s, 0.3 deg, 0.01 rad/s) and 10 ms delay
    set: ["sim.noise_pos_m=0.01", "sim.noise_vel_m_s=0.02", "sim.noise_att_rad=0.005",
          "sim.noise_rate_rad_s=0.01", "sim.delay_s=0.01"]

  - name: rate_50hz
    set: ["controller.rate_hz=50"]

  - name: rate_100hz
    set: ["controller.rate_hz=100"]

  - name: rate_250hz
    set: ["controller.rate_hz=250"]

  - name: start_60_30                    # hovering 20 m up, starting 60 deg rolled and 30 deg pitched
    duration_s: 15
    set: ["trajectory.type=hover", "trajectory.center_ned_m=[0, 0, -20]",
          "sim.initial.pos_ned_m=[0, 0, -20]", "sim.initial.rpy_deg=[60, 30, 0]",
          "sim.settle_time_s=10", "sim.att_settle_time_s=5"]

  - name: offset_1m                      # hovering, 1 m north of the hover point, level
    duration_s: 20
    set: ["trajectory.type=hover", "trajectory.center_ned_m=[0, 0, -5]", "sim.initial.pos_ned_m=[1, 0, -5]",
          "sim.initial.rpy_deg=[0, 0, 0]", "sim.settle_time_s=5"]

  - name: figure8_2ms                    # A = 2 m, 8.9 s per eight: 2.0 m/s peak
    duration_s: 30
    set: ["trajectory.type=figure8", "trajectory.center_ned_m=[0, 0, -5]", "trajectory.radius_m=2.0",
          "trajectory.period_s=8.9", "trajectory.ramp_s=3.0", "sim.initial.pos_ned_m=[0, 0, -5]",
          "sim.initial.rpy_deg=[0, 0, 0]", "sim.settle_time_s=10"]
