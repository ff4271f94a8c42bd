"""The values the mission state machine (:mod:`offboard.flight.mission`) takes and returns (pure;
re-exported there)."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Mapping, Optional

from offboard.core.types import Reference, VehicleState

EXIT_DONE, EXIT_FAILSAFE = 0, 1
MAV_LANDED_STATE_ON_GROUND = 1  # EXTENDED_SYS_STATE.landed_state


class Phase(str, enum.Enum):
    WAIT_ESTIMATE = "WAIT_ESTIMATE"
    STREAM_WARMUP = "STREAM_WARMUP"
    ARM = "ARM"
    SWITCH_MODE = "SWITCH_MODE"
    TAKEOFF = "TAKEOFF"
    FLY = "FLY"
    HOLD = "HOLD"
    LAND = "LAND"
    DISARM = "DISARM"
    DONE = "DONE"
    FAILSAFE = "FAILSAFE"


PHASE_CODE = {p: i for i, p in enumerate(Phase)}  # for the CSV


class Setpoint(str, enum.Enum):
    NONE = "none"  # stream nothing
    IDLE = "idle"  # on the ground: zero rates, idle thrust, level attitude
    TRACK = "track"  # the controller's output for ``Action.reference``


@dataclass(frozen=True)
class Ack:
    rx_s: float
    result: int


@dataclass(frozen=True)
class Observation:
    """What the runner knows at one cycle (local clock ``now_s``; vehicle clock in ``state``)."""

    now_s: float
    state: Optional[VehicleState] = None  # latest full estimate, None until one exists
    fresh: bool = False  # the state is not stale
    armed: Optional[bool] = None  # None until a HEARTBEAT
    mode: Optional[str] = None
    landed_state: Optional[int] = None  # None when EXTENDED_SYS_STATE never came
    acks: Mapping[int, Ack] = field(default_factory=dict)  # latest COMMAND_ACK per command
    interrupt: Optional[str] = None  # e.g. "interrupted (SIGINT)"
    error: Optional[str] = None  # a guard's reason (stale, fence, NaN, ...)
    texts: tuple[tuple[float, str], ...] = ()  # recent STATUSTEXTs (local rx time, text), oldest first
    missing: str = ""  # while there is no state: what has not arrived
    operator: Optional[str] = None  # an operator's request (offboard.bus.zenoh_bus): "hold", "land" or "arm"

    def on_ground(self) -> bool:
        if self.landed_state is not None and self.landed_state != 0:
            return self.landed_state == MAV_LANDED_STATE_ON_GROUND
        return not bool(self.armed)


@dataclass(frozen=True)
class Action:
    phase: Phase
    setpoint: Setpoint = Setpoint.NONE
    reference: Optional[Reference] = None
    command: Optional[tuple[int, tuple[float, ...]]] = None  # COMMAND_LONG to send now
    finished: bool = False
    exit_code: int = EXIT_DONE
    reason: str = ""
    traj_t_s: Optional[float] = None  # trajectory clock (vehicle s since FLY began)
    ground_hold: bool = False  # TAKEOFF before lift-off: level, zero rates, adaptation held
