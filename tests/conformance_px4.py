"""MAVLink protocol conformance, PX4's script: the same steps against the real PX4 SITL and the
bundled PX4 flavour (tests/sitl/test_sitl_px4.py compares them and keeps the explained list).

    python tests/conformance_px4.py --url udpin://127.0.0.1:14545 [--json]

The session (tests/conformance.py ``Session``) also renders PX4's EVENTs (offboard.mavlink.px4_events,
the SITL's metadata) into its texts. Steps, after waiting for PX4's pre-arm checks (SYS_STATUS
``MAV_SYS_STATUS_PREARM_CHECK`` healthy, at most 60 s):

- ``unrequested``, ``intervals``, ``unknown_command``, ``command_ack_targets``,
  ``data_stream``: as for ArduPilot (tests/conformance.py).
- ``params``: COM_OF_LOSS_T, COM_OBL_RC_ACT, COM_RC_IN_MODE, MPC_THR_HOVER, MPC_LAND_SPEED
  (present, type, integer values decoded bytewise), GUID_OPTIONS and SIM_FS_LAND_T (not
  PX4's: absent); PARAM_SET COM_OBL_RC_ACT 4 (echo, read-back), restored.
- ``offboard_disarmed``: from HOLD, DO_SET_MODE OFFBOARD with no setpoint ever sent: its ACK
  and the mode of the next HEARTBEAT; then arming there: the ACK, whether it armed, the texts
  about arming (PX4: an EVENT) and whether they name the missing offboard signal; HOLD again.
- ``arm_in_land``: LAND, then arming: the ACK, armed, and the texts about arming.
- ``modes``: DO_SET_MODE to POSCTL, ALTCTL, STABILIZED, RTL, LAND, MISSION, HOLD while disarmed:
  ACK, the mode and the base_mode flags of the next HEARTBEAT.
- ``offboard_signal``: in OFFBOARD (disarmed), SET_ATTITUDE_TARGET at 25 Hz with type_mask 128
  (rates), 7 (attitude), 0 (both), 135 (neither), thrust 0: whether PX4 counts it as an offboard
  signal, seen in SYS_STATUS's pre-arm bit (it can arm in OFFBOARD only with one), then 2 s of
  silence (the bit drops again after COM_OF_LOSS_T).
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
from pathlib import Path
from typing import Optional

if __name__ == "__main__" and __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.path.insert(0, str(Path(__file__).resolve().parent))

import conformance as C  # noqa: E402
from offboard.mavlink import modes  # noqa: E402

mavlink = C.mavlink
PREARM = 0x10000000
PX4_MODE_SEQUENCE = ("POSCTL", "ALTCTL", "STABILIZED", "RTL", "LAND", "MISSION", "HOLD")
PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_RC_IN_MODE", "MPC_THR_HOVER", "MPC_LAND_SPEED", "GUID_OPTIONS",
          "SIM_FS_LAND_T")
SIGNAL_MASKS = (128, 7, 0, 135)
INT_TYPES = (mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_INT32,
             mavlink.MAV_PARAM_TYPE_UINT8, mavlink.MAV_PARAM_TYPE_UINT16, mavlink.MAV_PARAM_TYPE_UINT32)


def _value(m) -> float:
    """PARAM_VALUE.param_value, integers decoded bytewise (PX4)."""
    if int(m.param_type) in INT_TYPES:
        return float(struct.unpack("<i", struct.pack("<f", m.param_value))[0])
    return float(m.param_value)


def _wire(value: float, ptype: int) -> float:
    return struct.unpack("<f", struct.pack("<i", int(value)))[0] if ptype in INT_TYPES else float(value)


def mode_of(hb) -> Optional[str]:
    return None if hb is None else modes.mode_name("px4", int(hb.custom_mode))


def prearm_ok(s: C.Session, t0: float, t1: float) -> Optional[bool]:
    """The pre-arm bit over [t0, t1): True if set in every SYS_STATUS, False if in none."""
    bits = [bool(m.onboard_control_sensors_health & PREARM) for t, m in s.sys_status if t0 <= t < t1]
    if not bits:
        return None
    return True if all(bits) else (False if not any(bits) else None)


def wait_prearm(s: C.Session, timeout_s: float = 60.0) -> None:
    """Until PX4's pre-arm checks pass (1 s of the SYS_STATUS bit)."""
    t0 = s.now()
    since: list = [None]

    def ok() -> bool:
        if not s.sys_status:
            return False
        t, m = s.sys_status[-1]
        since[0] = (since[0] or t) if m.onboard_control_sensors_health & PREARM else None
        return since[0] is not None and s.now() - since[0] >= 1.0

    if not s.pump(timeout_s, ok):
        raise C.ConformanceError(f"PX4 pre-arm checks not passed within {timeout_s:g} s")
    s.log(f"pre-arm checks pass after {s.now() - t0:.1f} s")


def _params(s: C.Session) -> dict:
    out: dict = {}
    for name in PARAMS:
        m = s.param_read(name)
        out[name] = {"present": False} if m is None else {
            "present": True, "type": int(m.param_type),
            "value": _value(m) if int(m.param_type) in INT_TYPES or name == "COM_OF_LOSS_T" else None,
            "_value": _value(m)}
    g = s.param_read("COM_OBL_RC_ACT")
    if g is None:
        out["set"] = {"done": False}
        return out
    ptype, old = int(g.param_type), _value(g)
    echo = s.param_set("COM_OBL_RC_ACT", _wire(4, ptype), ptype)
    back = s.param_read("COM_OBL_RC_ACT")
    restored = s.param_set("COM_OBL_RC_ACT", _wire(old, ptype), ptype)
    out["set"] = {"done": True, "echo_value": None if echo is None else _value(echo),
                  "read_back": None if back is None else _value(back),
                  "restored": None if restored is None else _value(restored) == old}
    return out


def _arm_attempt(s: C.Session) -> dict:
    n0 = len(s.texts)
    t_send = s.now()
    ack = s.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)
    s.pump(max(0.0, t_send + 1.5 - s.now()))
    hb = s.next_heartbeat(s.now())
    armed = None if hb is None else bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    if armed:
        s.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
    texts = [t for _, t in s.texts[n0:] if "ARM" in t.upper()]
    return {"ack": ack, "armed": armed, "_texts": texts, "says_arming_denied": any("Arming denied" in t for t in texts)}


def _offboard_disarmed(s: C.Session) -> dict:
    s.set_mode("HOLD")
    ack = s.set_mode("OFFBOARD")
    hb = s.next_heartbeat(s.now())
    arm = _arm_attempt(s)
    arm["names_offboard_signal"] = any("offboard signal" in t.lower() for t in arm["_texts"])
    back = s.set_mode("HOLD")
    return {"ack": ack, "mode": mode_of(hb), "arm": arm, "hold_ack": back}


def _arm_in_land(s: C.Session) -> dict:
    mode_ack = s.set_mode("LAND")
    hb = s.next_heartbeat(s.now())
    out = {"mode_ack": mode_ack, "mode": mode_of(hb), **_arm_attempt(s)}
    s.set_mode("HOLD")
    return out


def _modes(s: C.Session) -> dict:
    out: dict = {}
    for i, name in enumerate(PX4_MODE_SEQUENCE):
        ack = s.set_mode(name)
        hb = s.next_heartbeat(s.now())
        out[f"{i}_{name}"] = {"ack": ack, "mode": mode_of(hb), "base_mode": None if hb is None else int(hb.base_mode)}
    return out


def _offboard_signal(s: C.Session) -> dict:
    out: dict = {"offboard_ack": s.set_mode("OFFBOARD")}
    q = C._q_from_rpy(0.0, 0.0, 0.0)
    for mask in SIGNAL_MASKS:
        t0, t1 = s.stream_attitude_target(mask, q, (0.0, 0.0, 0.0), 0.0, warmup_s=1.5, window_s=1.0)
        t2 = s.now()
        s.pump(2.0)
        out[str(mask)] = {"signal": prearm_ok(s, t0, t1), "after_silence": prearm_ok(s, t2 + 1.5, s.now())}
    out["hold_ack"] = s.set_mode("HOLD")
    return out


STEPS = (
    ("unrequested", C._unrequested), ("intervals", C._intervals), ("params", _params),
    ("offboard_disarmed", _offboard_disarmed), ("arm_in_land", _arm_in_land), ("modes", _modes),
    ("offboard_signal", _offboard_signal), ("unknown_command", C._unknown_command),
    ("data_stream", C._data_stream), ("command_ack_targets", C._ack_targets),
)


def run(url: str, log=lambda m: None, prearm_timeout_s: float = 60.0) -> dict:
    return C.run(url, log=log, steps=STEPS, before=lambda s: wait_prearm(s, prearm_timeout_s))


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url", required=True)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    obs = run(args.url, log=lambda m: print(m, file=sys.stderr))
    if args.json:
        print(json.dumps(obs))
    else:
        for k, v in C.flatten(obs).items():
            print(f"{k} = {v}")
    return 0 if obs["completed"] else 1


if __name__ == "__main__":
    sys.exit(main())
