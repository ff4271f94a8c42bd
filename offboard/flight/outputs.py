"""Controller output -> setpoint bytes, one encoder per output mode (docs/control.md,
"Outputs to an autopilot"; docs/autopilots.md, "SET_ATTITUDE_TARGET").

- ``rates``: SET_ATTITUDE_TARGET, type_mask 128 (ignore attitude), body rates FRD [rad/s] =
  the sliding-manifold rate ``w_cmd``, thrust 0..1 through the thrust curve.
- ``attitude``: SET_ATTITUDE_TARGET with ``q_d`` (FRD in NED, [w,x,y,z]) and thrust. PX4:
  type mask 3 with the yaw-rate feed-forward (mask 7 would drop it). PX4 does not read
  ``body_yaw_rate`` as a body rate in this mask: mavlink_receiver.cpp
  (``handle_message_set_attitude_target``) copies it to ``yaw_sp_move_rate``, and
  mc_att_control's AttitudeControl.cpp adds it as a rotation about the *world* z axis
  (``q.inversed().dcm_z() * yawspeed_setpoint``). So the field carries the world-z (NED
  down) component of the desired angular velocity, e3 . R(q_d) w_d
  (:func:`world_yaw_rate`), not w_d's body z component (they differ once q_d is tilted). ArduCopter: type mask 0 with all three body rates of ``w_d`` as feed-forward
  (its ``input_quaternion(q, ang_vel_body)``): it takes all three rates or none, and a
  partial mask such as 3 re-initialises GUIDED on every message.
- ``torque``: SET_ACTUATOR_CONTROL_TARGET group 0, controls[0..2] = torque / the vehicle's
  torque authority per axis (:func:`torque_authority_nm`), controls[3] = thrust 0..1.
  Only the bundled vehicle takes it (PX4 >= 1.14 removed the message's handling).

- ``position``: the autopilot's own position control as a baseline: SET_POSITION_TARGET_LOCAL_NED
  with the reference's position, velocity, acceleration, yaw and yaw rate (type mask 0).

Thrust field semantics: PX4 reads SET_ATTITUDE_TARGET.thrust as normalised thrust;
ArduCopter as climb rate unless GUID_OPTIONS bit 3 is set, which ``link.thrust_field``
enforces (raises ThrustSemanticsError rather than fly thrust as a climb rate).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from offboard.core.allocation import allocation_matrix
from offboard.mavlink.link import Codec, thrust_field
from offboard.flight.safety import Command
from offboard.mavlink.modes import Flavour
from offboard.core.params import VehicleParams
from offboard.core.types import ControlOutput

OUTPUTS = ("rates", "attitude", "torque", "position")


def torque_authority_nm(v: VehicleParams) -> np.ndarray:
    """Per-axis torque [N m] that a normalised torque of 1 stands for.

    Row i of the allocation matrix A ([F, tau_x, tau_y, tau_z] = A w^2) sums to zero for the
    torque rows, so the largest torque about axis i with every w_j^2 in [w_min^2, w_max^2]
    is (w_max^2 - w_min^2) * (sum of the positive A_ij) = 0.5 sum_j |A_ij| (w_max^2 - w_min^2):
    full authority about a mid-range thrust. This is the same number as
    ``offboard.control.px4_loops.torque_max_nm``, so the bundled vehicle decodes it alike.
    """
    span = v.rotor_speed_max_rad_s ** 2 - v.rotor_speed_min_rad_s ** 2
    return 0.5 * np.abs(allocation_matrix(v)[1:4]).sum(axis=1) * span


def world_yaw_rate(q_d_wxyz, w_d_frd_rad_s) -> float:
    """e3 . R(q_d) w_d [rad/s]: the world (NED) z component of the body rate w_d of q_d, the
    yaw-rate feed-forward as PX4 applies it (module docstring)."""
    w, x, y, z = (float(c) for c in q_d_wxyz)
    n = w * w + x * x + y * y + z * z
    p, q, r = (float(c) for c in w_d_frd_rad_s)
    # third row of R(q) for a unit q, scaled by 1/|q|^2
    return (2.0 * (x * z - w * y) * p + 2.0 * (y * z + w * x) * q + (w * w - x * x - y * y + z * z) * r) / n


def command_of(out: ControlOutput, authority_nm: np.ndarray) -> Command:
    """The link-level command of one controller step (limits come later, SafetyGuard)."""
    return Command(
        rate_frd_rad_s=np.asarray(out.rate_cmd_frd_rad_s, dtype=float),
        q_d_wxyz=np.asarray(out.q_d_wxyz, dtype=float),
        yaw_rate_rad_s=world_yaw_rate(out.q_d_wxyz, out.w_d_frd_rad_s),
        torque_norm=np.asarray(out.torque_frd_nm, dtype=float) / authority_nm,
        thrust_norm=float(out.thrust_norm),
        rate_ff_frd_rad_s=np.asarray(out.w_d_frd_rad_s, dtype=float),
    )


def idle_command(thrust_norm: float) -> Command:
    """On the ground before take-off: level, no rotation, idle thrust."""
    z = np.zeros(3)
    return Command(z, np.array([1.0, 0.0, 0.0, 0.0]), 0.0, z, float(thrust_norm))


def ground_command(thrust_norm: float, yaw_rad: float) -> Command:
    """Take-off before lift-off: the controller's thrust, but level at the vehicle's own
    heading with zero body rates and no torque, so that neither the autopilot's rate loop
    nor its attitude target winds up while the ground holds the vehicle."""
    z = np.zeros(3)
    half = 0.5 * float(yaw_rad)
    return Command(z, np.array([np.cos(half), 0.0, 0.0, np.sin(half)]), 0.0, z, float(thrust_norm))


Encoder = Callable[[Codec, tuple[int, int], int, Command, Flavour, bool], bytes]


def encode_rates(codec: Codec, target: tuple[int, int], time_ms: int, cmd: Command, flavour: Flavour,
                 guid_thrust: bool) -> bytes:
    t = thrust_field(flavour, cmd.thrust_norm, guid_thrust)
    return codec.rates_thrust(target[0], target[1], time_ms, cmd.rate_frd_rad_s, t)


def encode_attitude(codec: Codec, target: tuple[int, int], time_ms: int, cmd: Command, flavour: Flavour,
                    guid_thrust: bool) -> bytes:
    t = thrust_field(flavour, cmd.thrust_norm, guid_thrust)
    if flavour == "ardupilot":  # all three body rates or none (a partial mask is refused)
        return codec.attitude_thrust(target[0], target[1], time_ms, cmd.q_d_wxyz, t,
                                     body_rates_ff=cmd.rate_ff_frd_rad_s)
    return codec.attitude_thrust(target[0], target[1], time_ms, cmd.q_d_wxyz, t, yaw_rate_ff=cmd.yaw_rate_rad_s)


def encode_torque(codec: Codec, target: tuple[int, int], time_ms: int, cmd: Command, flavour: Flavour,
                  guid_thrust: bool) -> bytes:
    tq = cmd.torque_norm
    return codec.actuator_controls(target[0], target[1], time_ms * 1000, float(tq[0]), float(tq[1]),
                                   float(tq[2]), cmd.thrust_norm)


def encode_position(codec: Codec, target: tuple[int, int], time_ms: int, cmd: Command, flavour: Flavour,
                    guid_thrust: bool) -> bytes:
    ref = cmd.reference
    return codec.position_target(target[0], target[1], time_ms, ref.pos_ned_m, ref.vel_ned_m_s, ref.acc_ned_m_s2,
                                 ref.yaw_rad, ref.yaw_rate_rad_s)


ENCODERS: dict[str, Encoder] = {"rates": encode_rates, "attitude": encode_attitude, "torque": encode_torque,
                                "position": encode_position}
