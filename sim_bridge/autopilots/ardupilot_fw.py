"""ArduCopter facts the bundled vehicle's MAVLink face needs (pure): the firmware version it
emulates and the telemetry stream groups of REQUEST_DATA_STREAM.

- :class:`Firmware` (``sim-vehicle --firmware``): 4.7.0-dev by default (the SITL in
  ``../shared/sitl``). 4.0.x: no ``GUID_OPTIONS`` parameter (added in Copter 4.1; a
  PARAM_REQUEST_READ of it gets no answer, as ``GCS_Param.cpp`` ``param_io_timer`` sends
  nothing for an unknown name, and SET_ATTITUDE_TARGET.thrust is always a climb rate);
  COMMAND_ACK sent with only command and result, i.e. to target 0/0; no ap_message for
  ATTITUDE_QUATERNION, ATTITUDE_TARGET, HIGHRES_IMU, ODOMETRY (the 4.0-era ``GCS_Common.cpp``
  ``mavlink_id_to_ap_message_id`` map has none; ATTITUDE is there), so SET_MESSAGE_INTERVAL for
  them is MAV_RESULT_FAILED with the STATUSTEXT ``"No ap_message for mavlink id (N)"``
  (``set_mavlink_message_id_interval``) and they are never sent. AUTOPILOT_VERSION carries
  ``major << 24 | minor << 16 | patch << 8 | type`` (``GCS_MAVLINK::send_autopilot_version``).
- :data:`STREAM_GROUPS`, :func:`request_data_stream`: ``GCS_MAVLINK::handle_request_data_stream``
  (``GCS_Param.cpp``) and ``all_stream_entries`` (``GCS_MAVLink_Parameters.cpp``; in 2025
  ``GCS_MAVLink_Copter.cpp``, same membership for these messages). Checked against the real
  SITL: after SET_MESSAGE_INTERVAL(LOCAL_POSITION_NED and ATTITUDE_QUATERNION, 100 Hz),
  REQUEST_DATA_STREAM(ALL, 4 Hz) brings LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE and
  SYS_STATUS to 4 Hz and leaves ATTITUDE_QUATERNION at 100 Hz.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Optional

# FIRMWARE_VERSION_TYPE (common.xml)
FIRMWARE_VERSION_TYPE_DEV, FIRMWARE_VERSION_TYPE_OFFICIAL = 0, 255

# MAV_DATA_STREAM id -> the bundled vehicle's messages in that ArduCopter stream group
# (GCS_MAVLink_Parameters.cpp: STREAM_EXTENDED_STATUS has SYS_STATUS, STREAM_POSITION has
# LOCATION (GLOBAL_POSITION_INT) and LOCAL_POSITION, STREAM_EXTRA1 has ATTITUDE; the other
# groups hold nothing this vehicle sends; ATTITUDE_QUATERNION, ATTITUDE_TARGET, HIGHRES_IMU,
# ODOMETRY and EXTENDED_SYS_STATE are in no group). MAV_DATA_STREAM_ALL (0) sets every group
# but PARAMS (GCS_Param.cpp handle_request_data_stream).
STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    1: (),  # RAW_SENSORS
    2: ("SYS_STATUS",),  # EXTENDED_STATUS
    3: (),  # RC_CHANNELS
    4: (),  # RAW_CONTROLLER
    6: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),  # POSITION
    10: ("ATTITUDE",),  # EXTRA1
    11: (),  # EXTRA2
    12: (),  # EXTRA3
}


def request_data_stream(stream_id: int, rate_hz: int, start_stop: int) -> Optional[dict[str, Optional[float]]]:
    """REQUEST_DATA_STREAM (#66) as ``GCS_MAVLINK::handle_request_data_stream`` and
    ``initialise_message_intervals_for_stream``: the new interval [s] (None: stopped) of each
    message in the group(s), or None when the request is ignored (start_stop not 0/1, unknown
    stream). The interval is ``1000 / rate`` integer milliseconds (``get_interval_for_stream``)."""
    if start_stop not in (0, 1):
        return None
    freq = int(rate_hz) if start_stop == 1 else 0
    if stream_id == 0:
        groups = list(STREAM_GROUPS)
    elif stream_id in STREAM_GROUPS:
        groups = [stream_id]
    else:
        return None
    interval = None if freq <= 0 else min(1000 // freq, 60000) * 1e-3
    return {name: interval for g in groups for name in STREAM_GROUPS[g]}


@dataclass(frozen=True)
class Firmware:
    """The ArduCopter version the flavour emulates (``sim-vehicle --firmware 4.0.7``)."""

    major: int = 4
    minor: int = 7
    patch: int = 0
    fw_type: int = FIRMWARE_VERSION_TYPE_DEV

    @classmethod
    def parse(cls, text: Optional[str]) -> "Firmware":
        """``"4.0.7"`` (official), ``"4.7.0-dev"``; None: the default 4.7.0-dev. ValueError
        (one line) for anything else."""
        if text is None:
            return cls()
        m = re.fullmatch(r"(\d+)\.(\d+)(?:\.(\d+))?(-dev)?", text.strip())
        if m is None or int(m.group(1)) != 4:
            raise ValueError(f"firmware {text!r}: expected an ArduCopter 4.x version such as 4.0.7 or 4.7.0-dev")
        return cls(4, int(m.group(2)), int(m.group(3) or 0),
                   FIRMWARE_VERSION_TYPE_DEV if m.group(4) else FIRMWARE_VERSION_TYPE_OFFICIAL)

    @property
    def legacy(self) -> bool:
        """4.0.x: no GUID_OPTIONS, broadcast COMMAND_ACKs, a smaller message map."""
        return (self.major, self.minor) < (4, 1)

    @property
    def sw_version(self) -> int:
        """AUTOPILOT_VERSION.flight_sw_version: major << 24 | minor << 16 | patch << 8 | type."""
        return (self.major << 24) | (self.minor << 16) | (self.patch << 8) | self.fw_type

    @property
    def no_ap_message(self) -> frozenset[int]:
        """MAVLink ids of streamed messages this version has no ap_message for."""
        return frozenset({31, 83, 105, 331}) if self.legacy else frozenset()

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.patch}" + ("-dev" if self.fw_type == FIRMWARE_VERSION_TYPE_DEV else "")
