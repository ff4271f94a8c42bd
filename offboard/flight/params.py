"""Config sections of a MAVLink flight (``fly`` / ``demo``): mission, safety, link.

Pure data, like ``offboard.core.params``; loaded by :func:`load_flight_config`, which reads the
same YAML preset as ``load_config`` (with ``extends`` and ``--set``) and splits off these
three sections, so one file carries gains and flight settings. Units in every name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Literal, Optional

from offboard import config as _config
from offboard.core.params import Config

Vec2 = tuple[float, float]


def _f(default, **bounds):
    return field(default=default, metadata=bounds)


@dataclass(frozen=True)
class MissionParams:
    """The mission sequence of ``offboard.flight.mission`` (PX4's offboard protocol)."""

    arm: bool = True  # arm the vehicle if it is not armed (False: wait for the pilot)
    takeoff: bool = True  # climb to the trajectory start when on the ground
    takeoff_speed_m_s: float = _f(0.8, gt=0.0)  # peak speed of the min-jerk climb
    takeoff_time_min_s: float = _f(4.0, gt=0.0)
    # the last part of the take-off: from rest at the trajectory's start point into the
    # trajectory's motion (mission.LeadIn); 1 s was too quick for the bundled vehicle (+-2.5 deg
    # of roll ringing in the demo), 3 s keeps the attitude error below 0.25 deg
    takeoff_settle_s: float = _f(3.0, ge=0.0)
    takeoff_climb_m: float = _f(1.0, gt=0.0)  # ground start: straight up this far before moving across
    liftoff_height_m: float = _f(0.1, gt=0.0)  # risen this far above the start: off the ground
    liftoff_speed_m_s: float = _f(0.3, gt=0.0)  # or climbing this fast
    liftoff_timeout_s: float = _f(5.0, gt=0.0)  # still on the ground this long after the climb's end: fail
    ground_lead_m: float = _f(0.3, gt=0.0)  # on the ground the climb's reference waits this far up
    duration_s: Optional[float] = _f(None, gt=0.0)  # trajectory phase; None: sim.duration_s
    on_done: Literal["land", "hold"] = "land"
    warmup_s: float = _f(1.0, ge=1.0)  # PX4: stream >= 1 s before switching (COM_OF_LOSS_T)
    estimate_timeout_s: float = _f(10.0, gt=0.0)  # for a valid position + attitude estimate
    command_timeout_s: float = _f(1.0, gt=0.0)  # per attempt, for COMMAND_ACK + HEARTBEAT
    command_retries: int = _f(4, ge=0)  # extra attempts after the first
    land_timeout_s: float = _f(60.0, gt=0.0)  # from LAND to landed
    disarm: bool = True  # disarm when landed (PX4 also auto-disarms, COM_DISARM_LAND)
    ground_idle_thrust: float = _f(0.0, ge=0.0, lt=1.0)  # setpoint thrust while on the ground
    set_guid_options: bool = False  # ArduPilot: set GUID_OPTIONS bit 3 if it is clear
    hover_throttle_param: bool = False  # read MPC_THR_HOVER (PX4) / MOT_THST_HOVER (ArduPilot)
    # ArduPilot: ATC_ANGLE_BOOST multiplies SET_ATTITUDE_TARGET.thrust by 1/cos(tilt) on top of
    # the controller's own tilt compensation; set it to 0 for the flight (restored afterwards)
    disable_angle_boost: bool = True
    # put back what the flight changed on the vehicle (parameters, message intervals) when it ends
    restore_on_exit: bool = True
    # the vehicle's own failsafe (PX4's offboard loss -> RTL, ArduCopter's GCS or battery
    # failsafe ...): "accept" ends the flight in the mode the autopilot chose when it is one
    # of offboard.mavlink.modes.safe_end_modes (RTL, LAND, HOLD ...) or a pilot mode, and commands
    # nothing over it; "override" asks for safety.failsafe_mode all the same
    autopilot_failsafe: Literal["accept", "override"] = "accept"


@dataclass(frozen=True)
class SafetyParams:
    """Guards applied on every cycle (``offboard.flight.safety``, ``offboard.flight.watches``)."""

    stale_after_s: float = _f(0.3, gt=0.0)  # no fresh state for this long -> failsafe
    thrust_min_norm: float = _f(0.05, ge=0.0, lt=1.0)  # in flight
    thrust_max_norm: float = _f(0.95, gt=0.0, le=1.0)
    rate_max_deg_s: float = _f(220.0, gt=0.0)  # per axis, commanded body rate
    tilt_max_deg: float = _f(60.0, gt=0.0, lt=90.0)  # measured tilt beyond it -> failsafe
    nan_hold_cycles: int = _f(5, ge=0)  # non-finite outputs: repeat the last good one this often
    fence_center_ne_m: Vec2 = (0.0, 0.0)  # of the horizontal geofence, local NED
    fence_radius_m: float = _f(30.0, gt=0.0)
    alt_min_m: float = -1.0  # altitude = -z_ned [m], bounds while flying
    alt_max_m: float = 30.0
    failsafe_mode: Literal["land", "hold"] = "land"
    # sustained saturation (offboard.flight.watches.SaturationWatch): in flight, when more than
    # saturation_fraction_max of the cycles of the last saturation_window_s are saturated
    # (cascade thrust/tilt/torque clamps, the guard's thrust limit, a position error beyond
    # saturation_err_m or an attitude error beyond saturation_att_err: with rate setpoints
    # the vehicle's own mixer saturates out of our sight), land rather than fight.
    # saturation_fraction_max = 1 turns it off.
    saturation_window_s: float = _f(2.0, gt=0.0)
    saturation_fraction_max: float = _f(0.8, gt=0.0, le=1.0)
    saturation_err_m: float = _f(0.3, gt=0.0)
    # and an attitude error |vec(q_e)| beyond this counts as off the track too (0.25: 29 degrees
    # from the attitude asked for; a weak rotor the position loop compensates shows here first,
    # the heading given up to hold the position)
    saturation_att_err: float = _f(0.25, gt=0.0, le=1.0)

    @property
    def tilt_max_rad(self) -> float:
        return math.radians(self.tilt_max_deg)

    @property
    def rate_max_rad_s(self) -> float:
        return math.radians(self.rate_max_deg_s)

    def __post_init__(self) -> None:
        if not self.thrust_min_norm < self.thrust_max_norm:
            raise ValueError("thrust_min_norm: must be below thrust_max_norm")
        if not self.alt_min_m < self.alt_max_m:
            raise ValueError("alt_min_m: must be below alt_max_m")


@dataclass(frozen=True)
class LinkParams:
    """Discovery and telemetry requests."""

    heartbeat_timeout_s: float = _f(30.0, gt=0.0)  # PX4 SITL may take tens of seconds to boot
    request_intervals: bool = True  # MAV_CMD_SET_MESSAGE_INTERVAL for what the loop needs
    state_rate_hz: Optional[float] = _f(None, gt=0.0)  # None: the loop rate (capped at 250)
    sysid: int = _f(255, ge=1, le=255)
    compid: int = _f(190, ge=0, le=255)
    # MAVLink 2 signing (offboard.mavlink.signing): the key file's path (never the key itself);
    # --key-file overrides it. With a key everything sent is signed, and received frames
    # that are unsigned, badly signed or replayed are dropped unless accept_unsigned.
    key_file: Optional[str] = None
    signing_link_id: int = _f(0, ge=0, le=255)
    accept_unsigned: bool = False


@dataclass(frozen=True)
class BusEndpoints:
    """Zenoh locators, e.g. ``tcp/127.0.0.1:7447`` (explicit: no scouting unless turned on)."""

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()


@dataclass(frozen=True)
class BusRos2Params:
    """ROS 2 interop (``offboard.bus.ros2``): nav_msgs/msg/Odometry on rmw_zenoh's key at
    ``bus.state_rate_hz``, and the liveliness tokens of a node and its publisher."""

    enabled: bool = False
    domain_id: int = _f(0, ge=0, le=232)  # ROS_DOMAIN_ID
    namespace: Optional[str] = None  # absolute ROS namespace, e.g. /v1; None: "/" + bus.namespace
    node_name: str = "offboard"
    topic: str = "odom"  # relative to the namespace, or absolute
    frame_id: str = "map"  # the world frame (ENU)
    child_frame_id: str = "base_link"  # the body frame (FLU)
    type_hash: Optional[str] = None  # None: RIHS01 of nav_msgs/msg/Odometry; Humble: TypeHashNotSupported
    depth: int = _f(10, ge=1)  # KEEP_LAST depth announced in the publisher's token

    def __post_init__(self) -> None:
        from offboard.bus import ros2  # pure, no zenoh

        checks = [("namespace", None if self.namespace is None else ros2.namespace_error(self.namespace)),
                  ("node_name", ros2.node_name_error(self.node_name)), ("topic", ros2.topic_error(self.topic)),
                  ("frame_id", ros2.frame_error(self.frame_id)),
                  ("child_frame_id", ros2.frame_error(self.child_frame_id)),
                  ("type_hash", None if self.type_hash is None else ros2.type_hash_error(self.type_hash))]
        for key, err in checks:
            if err:
                raise ValueError(f"{key}: {err}")


@dataclass(frozen=True)
class BusParams:
    """The Zenoh bus (``offboard.bus.zenoh_bus``, whose docstring is the schema). Off unless enabled here or
    with ``--zenoh ENDPOINT``."""

    enabled: bool = False
    endpoints: BusEndpoints = BusEndpoints()
    namespace: Optional[str] = None  # key prefix; None: fleet/v<vehicle sysid>
    mode: Literal["client", "peer", "router"] = "client"
    state_rate_hz: float = _f(50.0, gt=0.0)  # <ns>/state
    control_rate_hz: float = _f(50.0, gt=0.0)  # <ns>/control
    status_rate_hz: float = _f(1.0, gt=0.0)  # <ns>/status
    multicast_scouting: bool = False
    gossip: bool = False
    on_ground_station_lost: Literal["continue", "hold", "land"] = "continue"
    allow_arm: bool = False  # <ns>/arm accepted (with mission.arm false: the operator arms)
    queue_size: int = _f(256, ge=1)  # outgoing messages waiting for the publisher thread
    ros2: BusRos2Params = BusRos2Params()  # off unless bus.ros2.enabled


@dataclass(frozen=True)
class FlightParams:
    mission: MissionParams = MissionParams()
    safety: SafetyParams = SafetyParams()
    link: LinkParams = LinkParams()
    bus: BusParams = BusParams()


@dataclass(frozen=True)
class FlightConfig:
    """A preset plus its flight sections."""

    base: Config
    flight: FlightParams

    @property
    def mission(self) -> MissionParams:
        return self.flight.mission

    @property
    def safety(self) -> SafetyParams:
        return self.flight.safety

    @property
    def link(self) -> LinkParams:
        return self.flight.link

    @property
    def bus(self) -> BusParams:
        return self.flight.bus


_SECTIONS = _config.FLIGHT_SECTIONS


def load_flight_config(path: str | Path, overrides: Iterable[_config.Override] = ()) -> FlightConfig:
    """``load_config`` for a file that may also carry ``mission``, ``safety``, ``link``.

    ConfigError (one line, naming the file and key) for anything wrong.
    """
    path = Path(path)
    overrides = list(overrides)
    base_over = [o for o in overrides if _config.override_key(o).split(".")[0] not in _SECTIONS]
    flight_over = [o for o in overrides if o not in base_over]
    data = _config.load_tree(path)
    origins = data.get(_config.ORIGINS, {})
    data = _config.apply_overrides(data, flight_over)
    flight_data = {k: data.pop(k) for k in _SECTIONS if k in data}
    try:
        flight = _config.build(FlightParams, flight_data)
    except _config.ConfigError as exc:
        raise _config.ConfigError(f"{_config.error_origin(path, origins, str(exc), flight_over)}: {exc}") from None
    base = _config.config_from_tree(path, data, base_over)  # the rest: load_config's own checks
    return FlightConfig(base, flight)

