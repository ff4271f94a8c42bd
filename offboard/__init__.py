"""offboard: the paper's ABC + AFTSMC cascade as an offboard controller for PX4 and ArduPilot.

The public Python API, for flying the controller in one's own loop (docs/architecture.md):

    from offboard import Cascade, VehicleState, load_config, make_trajectory

    cfg = load_config("config/default.yaml")      # a preset, its vehicle and its gains
    ctrl = Cascade.from_config(cfg)                            # pure: no I/O, no clock
    traj = make_trajectory(cfg.trajectory)
    out = ctrl.update(state, traj.sample(t_s), dt_s)   # -> ControlOutput (thrust, torque, q_d, rates)
    rotors = Mixer(cfg.vehicle).allocate(out.thrust_n, out.torque_frd_nm)

Names are imported on first use, so ``import offboard`` stays cheap for the command line.
"""

from __future__ import annotations

import importlib
from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("offboard-aftsmc")
except _metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

_EXPORTS = {
    "load_config": "offboard.config",
    "ConfigError": "offboard.config",
    "Config": "offboard.core.params",
    "Cascade": "offboard.control.cascade",
    "Controller": "offboard.control.base",
    "make_controller": "offboard.controllers",
    "make_trajectory": "offboard.core.trajectory",
    "Trajectory": "offboard.core.trajectory",
    "VehicleState": "offboard.core.types",
    "Reference": "offboard.core.types",
    "ControlOutput": "offboard.core.types",
    "Mixer": "offboard.core.allocation",
    "ThrustCurve": "offboard.core.allocation",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'offboard' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
