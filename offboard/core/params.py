"""Typed, frozen parameter sets (pure data; loaded and validated by ``offboard.config``).

Every field carries its unit in its name or comment. Bounds live in the field metadata
(``gt``, ``ge``, ``le``, ``lt``) and are checked by the loader, which names the file and key.
Degrees exist only here, at the user-facing edge; the ``*_rad`` properties convert once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, Optional


Vec3 = tuple[float, float, float]


def _f(default, **bounds):
    return field(default=default, metadata=bounds)


# --- vehicle -------------------------------------------------------------------------------

@dataclass(frozen=True)
class VehicleParams:
    """Rigid body and rotors. Rotor i thrust b w_i^2 [N], drag torque c w_i^2 [N m]."""

    name: str = "unnamed"
    source: str = ""  # where the numbers come from
    mass_kg: float = _f(3.0, gt=0.0)
    inertia_kg_m2: Vec3 = _f((1.5, 1.5, 3.0), gt=0.0)  # diagonal of J, FRD
    frame: Literal["quad_x", "quad_plus"] = "quad_x"
    arm_length_m: float = _f(0.25, gt=0.0)  # rotor to centre of mass
    rotor_thrust_coeff: float = _f(1.0e-5, gt=0.0)  # b [N/(rad/s)^2]
    rotor_drag_coeff: float = _f(1.6e-7, gt=0.0)  # c [N m/(rad/s)^2]
    rotor_speed_min_rad_s: float = _f(0.0, ge=0.0)
    rotor_speed_max_rad_s: float = _f(1000.0, gt=0.0)
    motor_time_constant_s: float = _f(0.02, ge=0.0)  # first-order lag of rotor speed
    thrust_model_factor: float = _f(0.0, ge=0.0, le=1.0)  # PX4 THR_MDL_FAC
    hover_throttle: Optional[float] = _f(None, gt=0.0, lt=1.0)  # None: from the thrust curve

    @property
    def thrust_max_n(self) -> float:
        return 4.0 * self.rotor_thrust_coeff * self.rotor_speed_max_rad_s**2

    def __post_init__(self) -> None:
        if self.rotor_speed_min_rad_s >= self.rotor_speed_max_rad_s:
            raise ValueError("rotor_speed_min_rad_s: must be below rotor_speed_max_rad_s")


# --- controller ----------------------------------------------------------------------------

@dataclass(frozen=True)
class PositionGains:
    """Adaptive backstepping position loop (paper Steps 3 to 6, docs/control.md outer loop)."""

    law: Literal["paper", "backstepping"] = "paper"  # D5
    m: Vec3 = _f((0.3, 0.5, 0.6), gt=0.0)  # paper m_xp, m_yp, m_zp [1/s]
    eta: Vec3 = _f((0.01, 0.01, 0.01), ge=0.0)  # adaptation rates of n_hat
    n_hat0: Vec3 = _f((1.0, 1.0, 1.0), ge=0.0)  # initial n_hat [1/s]
    # D20 (ours): k of the backstepping Lyapunov function V = k e_p^2 / 2 + e_v^2 / 2 [1/s^2]; the
    # law becomes -(k - m^2) e_p - (m + n_hat) e_v (1: the derivation as printed)
    stiffness: Vec3 = _f((1.0, 1.0, 1.0), gt=0.0)
    # D22 (ours): cancel the disturbance acceleration d_o of a velocity observer in the law,
    # U -= d_o, beside the bias d_hat; the same observer feeds attitude.rate_ff: model (D21)
    disturbance_observer: bool = False
    observer_bandwidth_rad_s: float = _f(5.0, gt=0.0)  # D21, D22: both poles of the observer at -this
    n_max: float = _f(100.0, gt=0.0)  # D8 clamp
    dead_zone_m_s: float = _f(0.0, ge=0.0)  # D8: adapt only while |e_v| > this
    bias_enabled: bool = False  # D11
    # D14 (ours): n_hat does not grow while the last step hit the tilt or thrust clamp or
    # asked the rotors for a wrench they cannot make (adaptation anti-windup)
    anti_windup: bool = False
    # D15 (ours): leakage, n_hat_dot = eta e_v^2 - leak (n_hat - n_hat0) (sigma-modification):
    # n_hat decays back to n_hat0 with time constant 1/leak when e_v is small. 0: off (the paper)
    leak_1_s: float = _f(0.0, ge=0.0)
    bias_gamma: Vec3 = _f((0.5, 0.5, 0.5), ge=0.0)  # d_hat_dot = gamma_d e_v [1/s]
    bias_max_m_s2: float = _f(3.0, ge=0.0)  # |d_hat| <= this
    yaw_deg: Optional[float] = None  # D9: None = the trajectory's yaw
    tilt_max_deg: float = _f(60.0, gt=0.0, lt=90.0)
    thrust_min_n: float = _f(0.5, ge=0.0)
    thrust_max_n: Optional[float] = _f(None, gt=0.0)  # None: the vehicle's rotor limit
    thrust_projection: bool = False  # D13
    thrust_projection_min_frac: float = _f(0.05, ge=0.0, le=1.0)  # floor as a fraction of |f|
    # D16 (ours): while the tilt clamp is active, D13 projects the clamped force F b3_d on the
    # body axis instead of f (no full thrust sideways from a vehicle lying on its side)
    thrust_projection_clamped: bool = False
    # D18 (ours): the approach speed m e_p of the virtual velocity (eq. 13) limited to this norm
    # [m/s] (e_p scaled down in the law): from far away the vehicle flies at a bounded speed
    # instead of overshooting at the tilt limit. None: off (the paper)
    approach_speed_m_s: Optional[float] = _f(None, gt=0.0)

    @property
    def tilt_max_rad(self) -> float:
        return math.radians(self.tilt_max_deg)


@dataclass(frozen=True)
class AttitudeGains:
    """Adaptive fast terminal sliding mode attitude loop (paper Steps 7 to 9, 11)."""

    gamma1: float = _f(10.0, gt=0.0)
    gamma2: float = _f(30.0, ge=0.0)
    gamma3: float = _f(1.0, gt=0.0)
    yaw_gain_scale: float = _f(1.0, gt=0.0, le=1.0)  # gamma1, gamma2 of the z axis scaled (weak yaw authority)
    mu1: float = _f(5.0, gt=0.0)  # reaching-law rate (not given by the paper)
    n: int = _f(3, gt=0)  # r = n / l (paper: 3 / 5)
    l: int = _f(5, gt=0)
    eps: float = _f(0.01, gt=0.0, lt=1.0)  # switch point of Delta (not given by the paper)
    delta: Literal["paper", "smooth"] = "smooth"  # D6
    switch: Literal["sign", "tanh", "sat"] = "tanh"  # D7
    phi: float = _f(0.1, gt=0.0)  # boundary layer of tanh / sat
    lambda_: float = field(default=30.0, metadata={"ge": 0.0, "key": "lambda"})  # K_hat rate
    K_hat0: Vec3 = _f((0.1, 0.1, 0.1), ge=0.0)
    K_max: float = _f(50.0, gt=0.0)  # D8 clamp
    dead_zone: float = _f(0.0, ge=0.0)  # D8: adapt only while |s_i| > this
    # D14 (ours): K_hat does not grow while the last step asked the rotors (the vehicle's
    # allocation, offboard.core.allocation) for a wrench they cannot make
    anti_windup: bool = False
    # D15 (ours): leakage, K_hat_dot = lambda ||s|| - leak (K_hat - K_hat0) (sigma-modification
    # with sigma = leak / lambda): K_hat decays back to K_hat0 with time constant 1/leak when
    # ||s|| is small, and stays bounded by K_hat0 + lambda sup||s|| / leak. 0: off (the paper)
    leak_1_s: float = _f(0.0, ge=0.0)
    # D12: w_d, w_d_dot of q_d: "filter" differentiates q_d, "flat" from the reference's jerk
    # and snap, "model" (D21, ours) from the position law's own derivative along the model;
    # "limited" (D16, ours): the attitude loop tracks a reference q_r that follows q_d with its
    # body rate and acceleration limited (offboard.control.reference)
    rate_ff: Literal["filter", "flat", "model", "none", "limited"] = "filter"
    filter_wn_rad_s: float = _f(40.0, gt=0.0)  # second-order filter of q_d (and D16's bandwidth)
    filter_zeta: float = _f(1.0, gt=0.0)
    ref_rate_max_rad_s: Vec3 = _f((6.0, 6.0, 2.0), gt=0.0)  # D16: |w_r| per axis (roll, pitch, yaw)
    ref_acc_max_rad_s2: Vec3 = _f((20.0, 20.0, 4.0), gt=0.0)  # D16: |w_r_dot| per axis
    ref_tilt_priority_deg: float = _f(10.0, gt=0.0)  # D16: heading waits while the tilt error >> this
    torque_max_nm: Optional[Vec3] = _f(None, gt=0.0)  # None: no clamp beyond allocation
    # D23 (ours): a wrench the rotors cannot make is desaturated in the controller as PX4's
    # allocator does (roll/pitch, then thrust, then yaw) before it is sent, so a vehicle whose
    # mixer or ESCs only clip gets the wrench a priority mixer makes
    desaturation: Literal["priority", "none"] = "none"

    @property
    def r(self) -> float:
        return self.n / self.l

    def __post_init__(self) -> None:
        if not self.n < self.l:
            raise ValueError("n: must be below l (0 < r = n/l < 1)")


@dataclass(frozen=True)
class ControllerConfig:
    # the controller flown: a built-in name (`offboard controllers` lists them; abc_aftsmc is the
    # paper's cascade) or module:Class / file.py:Class for your own (docs/controllers.md)
    law: str = "abc_aftsmc"
    rate_hz: float = _f(100.0, gt=0.0, le=2000.0)
    # "position": not our controller but the autopilot's own position control, as a baseline
    # (SET_POSITION_TARGET_LOCAL_NED of the same reference; the cascade runs beside it only so
    # that the error figures are computed the same way)
    output: Literal["rates", "attitude", "torque", "position"] = "rates"
    dt_max_s: float = _f(0.1, gt=0.0)  # dt is clamped to this
    # Linux SCHED_FIFO priority of the loop thread in `fly` (offboard.process.rt); 0: normal
    # scheduling. Asked for and not permitted -> a one-line error, not a silent fallback.
    realtime_priority: int = _f(0, ge=0, le=99)
    # the autopilot's rate-loop bandwidth: with output rates/attitude, `gains: auto` keeps the
    # manifold bandwidth below 0.65 of it (PX4's default-tuned rate loop: about 12 rad/s)
    rate_loop_bandwidth_rad_s: float = _f(12.0, gt=0.0)
    # the loop's ticks: on the local clock ("wall"), or at rate_hz of the vehicle's own time
    # ("vehicle", offboard.flight.pacing: a simulator running faster or slower than real time is
    # commanded as often per simulated second)
    clock: Literal["wall", "vehicle"] = "wall"


# --- trajectory ----------------------------------------------------------------------------

@dataclass(frozen=True)
class TrajectoryConfig:
    """Reference in NED. ``paper``: x = 4 cos(0.1 t), y = 4 cos(0.2 t), z = -(t/15 + 1)."""

    type: Literal["paper", "hover", "circle", "figure8", "waypoints"] = "paper"
    center_ned_m: Vec3 = (0.0, 0.0, -2.0)  # hover point, circle and figure-eight centre
    radius_m: float = _f(2.0, gt=0.0)  # circle radius, figure-eight half width
    period_s: float = _f(20.0, gt=0.0)  # one lap
    yaw_deg: float = 0.0
    ramp_s: float = _f(0.0, ge=0.0)  # circle/figure8: smooth speed-up over this time
    waypoints_ned_m: tuple[Vec3, ...] = ()
    segment_time_s: Optional[float] = _f(None, gt=0.0)  # None: from cruise_speed_m_s
    cruise_speed_m_s: float = _f(1.0, gt=0.0)
    time_offset_s: float = 0.0  # the reference is sampled at t + offset

    @property
    def yaw_rad(self) -> float:
        return math.radians(self.yaw_deg)


# --- simulation ----------------------------------------------------------------------------

ParamName = Literal["mass", "ixx", "iyy", "izz", "none"]


@dataclass(frozen=True)
class InitialState:
    pos_ned_m: Vec3 = (0.0, 0.0, 0.0)
    vel_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    rpy_deg: Vec3 = (0.0, 0.0, 0.0)  # roll, pitch, yaw (ZYX)
    rate_frd_rad_s: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ParamVariation:
    """The paper's four time-varying changes a_i sin(w_i t + p_i), added to the plant only.
    ``relative``: each amplitude scaled by the vehicle's own value over the paper's vehicle's
    (m 3 kg, J diag(1.5, 1.5, 3) kg m^2), so a 0.6 kg racer sees the same fractions as the
    paper's 3 kg, not an inertia change 16 times its own."""

    enabled: bool = True
    scale: float = _f(1.0, ge=0.0)
    relative: bool = False
    mapping: tuple[ParamName, ParamName, ParamName, ParamName] = ("mass", "ixx", "iyy", "izz")


AxisName = Literal["roll", "pitch", "yaw"]


@dataclass(frozen=True)
class AttitudeReference:
    """Attitude-only reference mode (the flip scenarios): instead of a position
    trajectory, every controller's attitude part tracks q_d(t) = a rotation about one body
    axis at a constant rate, from ``start_s`` for ``turns`` full turns (then level), while the
    runner holds altitude with the thrust (tilt-compensated, minimum thrust when inverted)."""

    enabled: bool = False
    axis: AxisName = "pitch"
    rate_deg_s: float = _f(90.0, gt=0.0)
    start_s: float = _f(1.0, ge=0.0)
    turns: float = _f(1.0, gt=0.0)
    yaw_rate_deg_s: float = 0.0  # a simultaneous heading change about the world z axis
    alt_p_1_s2: float = _f(1.0, ge=0.0)  # altitude hold: a_z = -kp e_z - kd v_z
    alt_d_1_s: float = _f(2.0, ge=0.0)

    @property
    def rate_rad_s(self) -> float:
        return math.radians(self.rate_deg_s)


@dataclass(frozen=True)
class SimConfig:
    physics_rate_hz: float = _f(1000.0, gt=0.0, le=100000.0)
    duration_s: float = _f(60.0, gt=0.0)
    settle_time_s: float = _f(10.0, ge=0.0)  # position figures "settled" after this
    att_settle_time_s: float = _f(5.0, ge=0.0)  # attitude figures "settled" after this
    seed: int = 0
    initial: InitialState = InitialState()
    param_variation: ParamVariation = ParamVariation()
    motors: bool = False  # rotor speeds with lag and limits; False: F, tau applied directly
    # wrench -> rotor speeds when motors is on (offboard.core.allocation.Mixer): "priority"
    # (roll/pitch, then thrust, then yaw, as PX4 without airmode) or "clip" (per rotor)
    mixer: Literal["priority", "clip"] = "priority"
    force_disturbance_ned_n: Vec3 = (0.0, 0.0, 0.0)
    torque_disturbance_frd_nm: Vec3 = (0.0, 0.0, 0.0)
    drag_linear_n_s_m: Vec3 = _f((0.0, 0.0, 0.0), ge=0.0)  # per axis, on air-relative velocity
    drag_quadratic_n_s2_m2: Vec3 = _f((0.0, 0.0, 0.0), ge=0.0)
    wind_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    gust_amplitude_m_s: Vec3 = (0.0, 0.0, 0.0)
    gust_period_s: float = _f(5.0, gt=0.0)
    noise_pos_m: float = _f(0.0, ge=0.0)  # standard deviations of the sensor noise
    noise_vel_m_s: float = _f(0.0, ge=0.0)
    noise_att_rad: float = _f(0.0, ge=0.0)
    noise_rate_rad_s: float = _f(0.0, ge=0.0)
    delay_s: float = _f(0.0, ge=0.0)  # measurement delay seen by the controller
    ground: bool = True  # the vehicle cannot sink below ground_down_m
    ground_down_m: float = 0.0
    plant_mass_scale: float = _f(1.0, gt=0.0)  # plant only: the controller keeps vehicle.mass_kg
    plant_inertia_scale: float = _f(1.0, gt=0.0)  # plant only: J of the plant = scale * vehicle J
    attitude_reference: AttitudeReference = AttitudeReference()


@dataclass(frozen=True)
class Acceptance:
    """Bounds a flight must meet for `demo` (and `simulate --check`) to exit 0."""

    pos_rmse_settled_m_max: float = _f(0.5, gt=0.0)
    att_err_max_settled_max: float = _f(0.05, gt=0.0)  # |e| of the error quaternion
    reach_threshold: float = _f(0.01, gt=0.0)  # |s| below this counts as reached


# --- baselines of `offboard compare` --------------------------------------------------------

@dataclass(frozen=True)
class PX4BaselineGains:
    """Gains of the ``px4_cascade`` baseline, by PX4 parameter name (defaults: PX4's own,
    ``offboard.control.px4_loops``). Rate gains in PX4's normalized-torque units."""

    mpc_xy_p: float = _f(0.95, ge=0.0)  # [1/s]
    mpc_z_p: float = _f(1.0, ge=0.0)  # [1/s]
    mpc_xy_vel_p_acc: float = _f(1.8, gt=0.0)  # [1/s]
    mpc_xy_vel_i_acc: float = _f(0.4, ge=0.0)  # [1/s^2]
    mpc_xy_vel_d_acc: float = _f(0.2, ge=0.0)  # [-]
    mpc_z_vel_p_acc: float = _f(4.0, gt=0.0)  # [1/s]
    mpc_z_vel_i_acc: float = _f(2.0, ge=0.0)  # [1/s^2]
    mpc_z_vel_d_acc: float = _f(0.0, ge=0.0)  # [-]
    mpc_thr_xy_marg: float = _f(0.3, ge=0.0, le=0.5)  # [normalized thrust]
    mpc_veld_lp_hz: float = _f(5.0, gt=0.0)  # [Hz]
    mpc_tiltmax_air_deg: float = _f(45.0, gt=0.0, lt=90.0)
    mc_att_p: Vec3 = _f((6.5, 6.5, 2.8), ge=0.0)  # MC_ROLL_P, MC_PITCH_P, MC_YAW_P [1/s]
    mc_yaw_weight: float = _f(0.4, ge=0.0, le=1.0)
    mc_rate_p: Vec3 = _f((0.15, 0.15, 0.2), ge=0.0)  # MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P
    mc_rate_i: Vec3 = _f((0.2, 0.2, 0.1), ge=0.0)  # MC_*RATE_I
    mc_rate_d: Vec3 = _f((0.003, 0.003, 0.0), ge=0.0)  # MC_*RATE_D


@dataclass(frozen=True)
class GeometricBaselineGains:
    """Gains of the ``geometric`` (Lee et al. 2010) and ``geometric_integral`` (Goodarzi,
    Lee & Lee 2013) baselines. A gain left out (None) is Lee's example scaled to the vehicle
    (``offboard.control.baselines.geometric``)."""

    kx_n_m: Optional[Vec3] = _f(None, ge=0.0)
    kv_n_s_m: Optional[Vec3] = _f(None, ge=0.0)
    kR_nm_rad: Optional[Vec3] = _f(None, ge=0.0)
    kW_nm_s_rad: Optional[Vec3] = _f(None, ge=0.0)
    # integral terms (geometric_integral only): None = the scaled defaults of that module
    ki_n_m: Optional[Vec3] = _f(None, ge=0.0)  # position: -ki sat(e_i), e_i = int(e_v + c1 e_x)
    c1_1_s: Optional[float] = _f(None, ge=0.0)  # [1/s]
    ki_sat_n: Optional[float] = _f(None, gt=0.0)  # |ki e_i| bound per axis [N]
    kI_nm_rad: Optional[Vec3] = _f(None, ge=0.0)  # attitude: -kI e_I, e_I = int(e_W + c2 e_R)
    c2_1_s: Optional[float] = _f(None, ge=0.0)  # [1/s]
    kI_sat_nm: Optional[float] = _f(None, gt=0.0)  # |kI e_I| bound per axis [N m]
    # factors on k_x, k_v, k_R, k_W as given above or scaled (what `offboard tune` searches:
    # a factor keeps the vehicle scaling, so one search space fits every vehicle)
    kx_scale: float = _f(1.0, gt=0.0)
    kv_scale: float = _f(1.0, gt=0.0)
    kR_scale: float = _f(1.0, gt=0.0)
    kW_scale: float = _f(1.0, gt=0.0)


@dataclass(frozen=True)
class IndiBaselineGains:
    """Gains of the ``indi`` baseline (flatness feed-forward position loop, incremental
    nonlinear dynamic inversion of the thrust vector and of the angular acceleration;
    ``offboard.control.baselines.indi``). A gain left out (None) is scaled to the vehicle there."""

    pos_p_1_s2: Optional[Vec3] = _f(None, ge=0.0)  # commanded acceleration per m of position error [1/s^2]
    pos_d_1_s: Optional[Vec3] = _f(None, ge=0.0)  # per m/s of velocity error [1/s]
    pos_i_1_s3: Vec3 = _f((0.0, 0.0, 0.0), ge=0.0)  # per m s of integrated position error [1/s^3]; 0: none
    pos_i_max_m_s2: float = _f(3.0, ge=0.0)  # |integral term| bound per axis [m/s^2]
    att_p_1_s: Optional[Vec3] = _f(None, ge=0.0)  # rate setpoint per rad of tilt (roll, pitch) and yaw error [1/s]
    rate_p_1_s: Optional[Vec3] = _f(None, gt=0.0)  # angular acceleration per rad/s of rate error [1/s]
    # bound of the attitude P's rate (feed-forward apart); None: only the braking bound
    # sqrt(2 alpha_brake angle) of offboard.control.baselines.indi
    rate_max_rad_s: Optional[Vec3] = _f(None, gt=0.0)
    # cut-offs of the second-order Butterworth low-passes, each held at a quarter of the
    # controller's rate at most: the angular loop's (gyro derivative and torque estimate alike)
    filter_hz: float = _f(10.0, gt=0.0)
    # and the position loop's (velocity derivative and thrust-vector estimate alike)
    accel_filter_hz: float = _f(3.0, gt=0.0)
    outer_indi: bool = True  # False: the thrust vector from the nominal model, m (g e3 - a_cmd) (NED)
    # factors on the gains as given above or scaled (what `offboard tune` searches)
    pos_p_scale: float = _f(1.0, gt=0.0)
    pos_d_scale: float = _f(1.0, gt=0.0)
    att_p_scale: float = _f(1.0, gt=0.0)
    rate_p_scale: float = _f(1.0, gt=0.0)


@dataclass(frozen=True)
class BaselineGains:
    px4: PX4BaselineGains = PX4BaselineGains()
    geometric: GeometricBaselineGains = GeometricBaselineGains()
    indi: IndiBaselineGains = IndiBaselineGains()


@dataclass(frozen=True)
class Config:
    gravity_m_s2: float = _f(9.8, gt=0.0)  # one value of g per preset
    vehicle: VehicleParams = VehicleParams()
    controller: ControllerConfig = ControllerConfig()
    position: PositionGains = PositionGains()
    attitude: AttitudeGains = AttitudeGains()
    trajectory: TrajectoryConfig = TrajectoryConfig()
    sim: SimConfig = SimConfig()
    acceptance: Acceptance = Acceptance()
    baselines: BaselineGains = BaselineGains()  # only `offboard compare`'s baselines read it
