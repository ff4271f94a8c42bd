"""The MAVLink edge of the controller in one name space: URLs, a sans-I/O codec, telemetry,
a thin transport (``from offboard.mavlink import link as L``).

The four layers, each usable without the next, live in their own modules:

- :mod:`offboard.mavlink.url`: :func:`parse_url` / :class:`LinkUrl`, the link URL in pymavlink's and
  MAVSDK's spellings.
- :mod:`offboard.mavlink.codec`: :class:`Codec`, bytes in, pymavlink messages out, and encoders that
  return the bytes of one MAVLink 2 frame; MAVLink 2 signing. No sockets, no clocks.
- :mod:`offboard.mavlink.telemetry`: :class:`TelemetryAggregator`, decoded messages in (with the
  local receive time the caller read from its own clock), :class:`~offboard.core.types.VehicleState`
  out. No sockets, no clocks.
- :mod:`offboard.mavlink.transport`: :class:`MavlinkLink`, a pymavlink connection used only to move
  bytes, plus the blocking set-up conversations (discovery, commands with ACK matching,
  parameters). Its time comes from the ``clock`` callable it is given.

Only the codec and the transport import pymavlink (docs/architecture.md). Protocol facts
used here are in docs/autopilots.md.
"""

from __future__ import annotations

from offboard.mavlink.url import (DEFAULT_BAUD, LinkUrl, LinkUrlError, UrlKind, one_line, parse_url)
from offboard.mavlink.codec import (ARM_FORCE_MAGIC, AUTOPILOT_COMPID, Codec, DEFAULT_COMPID, DEFAULT_SYSID,
                                    DIALECT, DIALECT_MODULE, GUID_OPTIONS_SET_ATTITUDE_TARGET_THRUST,
                                    IGNORE_ATTITUDE, IGNORE_PITCH_RATE, IGNORE_ROLL_RATE, IGNORE_THROTTLE,
                                    IGNORE_YAW_RATE, MASK_ATTITUDE_THRUST, MASK_ATTITUDE_THRUST_RATES,
                                    MASK_ATTITUDE_THRUST_YAW_RATE, MASK_RATES_THRUST,
                                    MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE,
                                    MAV_CMD_GET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_MESSAGE,
                                    MAV_CMD_SET_MESSAGE_INTERVAL, MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS,
                                    PARAM_TYPE_INT32, PARAM_TYPE_REAL32, ThrustSemanticsError, UNIT_Q_TOL,
                                    enable_signing, finite, param_from_wire, param_id, param_name, param_to_wire,
                                    signing_counters, thrust_field)
from offboard.mavlink.telemetry import (ALIGN_MAX_S, AckSample, AttitudeSample, BatterySample, HeartbeatSample,
                                        LandedSample, PositionSample, STATUSTEXT_KEPT, StatusText,
                                        TelemetryAggregator, TelemetryCounters, ack_is_for, aligned_position)
from offboard.mavlink.transport import (Clock, Discovery, LinkError, LinkTimeout, MavlinkLink, Message)
from offboard.mavlink.codec import DIALECT_MODULE as _mavlink  # noqa: F401  (the pymavlink dialect module)

__all__ = ["DEFAULT_BAUD", "LinkUrl", "LinkUrlError", "UrlKind", "one_line", "parse_url", "ARM_FORCE_MAGIC",
           "AUTOPILOT_COMPID", "Codec", "DEFAULT_COMPID", "DEFAULT_SYSID", "DIALECT", "DIALECT_MODULE",
           "GUID_OPTIONS_SET_ATTITUDE_TARGET_THRUST", "IGNORE_ATTITUDE", "IGNORE_PITCH_RATE", "IGNORE_ROLL_RATE",
           "IGNORE_THROTTLE", "IGNORE_YAW_RATE", "MASK_ATTITUDE_THRUST", "MASK_ATTITUDE_THRUST_RATES",
           "MASK_ATTITUDE_THRUST_YAW_RATE", "MASK_RATES_THRUST", "MAV_CMD_COMPONENT_ARM_DISARM",
           "MAV_CMD_DO_SET_MODE", "MAV_CMD_GET_MESSAGE_INTERVAL", "MAV_CMD_REQUEST_MESSAGE",
           "MAV_CMD_SET_MESSAGE_INTERVAL", "MAV_RESULT_ACCEPTED", "MAV_RESULT_IN_PROGRESS", "PARAM_TYPE_INT32",
           "PARAM_TYPE_REAL32", "ThrustSemanticsError", "UNIT_Q_TOL", "enable_signing", "finite",
           "param_from_wire", "param_id", "param_name", "param_to_wire", "signing_counters", "thrust_field",
           "ALIGN_MAX_S", "AckSample", "AttitudeSample", "BatterySample", "HeartbeatSample", "LandedSample",
           "PositionSample", "STATUSTEXT_KEPT", "StatusText", "TelemetryAggregator", "TelemetryCounters",
           "ack_is_for", "aligned_position", "Clock", "Discovery", "LinkError", "LinkTimeout", "MavlinkLink",
           "Message"]
