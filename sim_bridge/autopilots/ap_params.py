"""Parameter tables of the bundled vehicle's autopilots (pure): typed, bounded, ordered,
with the two PARAM_VALUE encodings (PX4 bytewise, ArduPilot C cast)."""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Literal

Flavour = Literal["px4", "ardupilot"]


@dataclass(frozen=True)
class ParamSpec:
    name: str  # at most 16 characters (PARAM_VALUE.param_id)
    default: float
    kind: Literal["float", "int"]
    lo: float
    hi: float
    unit: str
    doc: str


class ParamTable:
    """The parameters the vehicle honours: ordered, typed, bounded."""

    def __init__(self, specs: tuple[ParamSpec, ...]):
        self.specs = {s.name: s for s in specs}
        self.names = tuple(s.name for s in specs)
        self.values: dict[str, float] = {s.name: (int(s.default) if s.kind == "int" else float(s.default)) for s in specs}

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def index(self, name: str) -> int:
        return self.names.index(name)

    def set(self, name: str, value: float) -> tuple[bool, str]:
        spec = self.specs.get(name)
        if spec is None:
            return False, f"unknown parameter {name!r}"
        if not math.isfinite(value):
            return False, f"{name}: not finite"
        if spec.kind == "int":
            if value != int(value):
                return False, f"{name}: must be an integer"
            value = int(value)
        if not spec.lo <= value <= spec.hi:
            return False, f"{name}: {value} outside [{spec.lo}, {spec.hi}]"
        self.values[name] = value if spec.kind == "int" else float(value)
        return True, ""


def encode_param_value(flavour: Flavour, spec: ParamSpec, value: float) -> float:
    """PARAM_VALUE.param_value: PX4 sends INT32 bytewise (the float holds the int's bits,
    MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot casts (PARAM_ENCODE_C_CAST)."""
    if spec.kind == "int" and flavour == "px4":
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param_value(flavour: Flavour, spec: ParamSpec, raw: float) -> float:
    if spec.kind == "int" and flavour == "px4":
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)
