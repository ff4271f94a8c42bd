"""The controllers by name: the one place a controller is built from a config, for
``offboard simulate``, ``fly``, ``demo``, ``compare`` and ``tune`` alike.

``controller.law`` (and ``--controller``) is either a built-in name (``CONTROLLERS``, listed by
``offboard controllers``) or ``module:Class`` / ``path/to/file.py:Class``: a class written outside
the package that implements :class:`offboard.control.base.Controller`, built by its
``from_config(cfg)`` classmethod when it has one, else by ``Class(cfg)`` (docs/controllers.md).
A module path is imported with the current directory first on ``sys.path``, as ``python -m``
would.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from dataclasses import replace
from pathlib import Path
from typing import Callable

from offboard.config import load_config
from offboard.control.base import Controller, missing_members
from offboard.core.params import Config

OURS = "abc_aftsmc"
OURS_PUBLISHED = "abc_aftsmc_paper"  # ours too: never the "best baseline"

# name -> (module, class, what it is); built by Class.from_config(cfg) where the class has it (ours:
# Cascade(vehicle, position, attitude, g) beside it), else Class(cfg); the paper row from paper_laws(cfg)
BUILTIN: dict[str, tuple[str, str, str]] = {
    "abc_aftsmc": ("offboard.control.cascade", "Cascade",
                   "ABC + AFTSMC, the paper's cascade with docs/control.md's corrections (ours)"),
    "abc_aftsmc_paper": ("offboard.control.cascade", "Cascade",
                         "the same cascade with the paper's laws and Table 3 gains as published"),
    "euler_ftsmc": ("offboard.control.baselines.euler_ftsmc", "EulerFTSMC",
                    "Euler-angle fast terminal sliding mode (Labbadi & Cherkaoui 2019)"),
    "px4_cascade": ("offboard.control.baselines.px4_cascade", "PX4Cascade",
                    "PX4 v1.14's position, attitude and rate loops (mc_pos_control, mc_att_control, rate_control)"),
    "geometric": ("offboard.control.baselines.geometric", "GeometricSE3",
                  "geometric PD on SE(3) (Lee, Leok & McClamroch 2010)"),
    "geometric_integral": ("offboard.control.baselines.geometric", "GeometricIntegral",
                           "geometric PID on SE(3) (Goodarzi, Lee & Lee 2013)"),
    "indi": ("offboard.control.baselines.indi", "IndiFlatness",
             "INDI rate loop with flatness feed-forward (Smeur et al. 2016; Tal & Karaman 2021)"),
}
CONTROLLERS = tuple(BUILTIN)
# what the flight loop calls; update_attitude is needed only by the attitude-only scenarios
FLIGHT_MEMBERS = ("name", "reset", "update")

PAPER_PRESET = Path(__file__).resolve().parents[1] / "config" / "paper.yaml"


class ControllerError(ValueError):
    """A controller that cannot be built: one line naming the key and the value."""


def paper_laws(cfg: Config) -> Config:
    """``cfg`` with its ``position`` and ``attitude`` sections (the laws and their gains)
    replaced by those of the paper preset (``config/paper.yaml``): the paper's Step 4
    position law, no bias, no thrust projection, its switch of Delta, Table 3's gains, no
    anti-windup; the vehicle, the rates and the plant stay the scenario's."""
    path = PAPER_PRESET
    if not path.exists():  # installed package: the presets ship as offboard/presets
        path = Path(__file__).resolve().parent / "presets" / "paper.yaml"
    paper = load_config(path)
    return replace(cfg, position=paper.position, attitude=paper.attitude)


def _builtin(name: str, cfg: Config):
    module, cls_name, _ = BUILTIN[name]
    cls = getattr(importlib.import_module(module), cls_name)
    build: Callable = getattr(cls, "from_config", None) or cls
    if name == OURS_PUBLISHED:
        ctrl = build(paper_laws(cfg))
        ctrl.name = OURS_PUBLISHED
        return ctrl
    return build(cfg)


def _import_module(spec: str, where: str):
    if spec.endswith(".py"):
        path = Path(spec).expanduser()
        if not path.is_file():
            raise ControllerError(f"{where}: {spec!r}: no such file")
        mod_name = f"offboard_user_controller_{path.stem}"
        loader = importlib.util.spec_from_file_location(mod_name, path)
        module = importlib.util.module_from_spec(loader)
        sys.modules[mod_name] = module
        try:
            loader.loader.exec_module(module)
        except Exception as exc:  # noqa: BLE001 - the user's module: its error, in one line
            del sys.modules[mod_name]
            raise ControllerError(f"{where}: importing {spec!r} failed: {type(exc).__name__}: {exc}") from None
        return module
    cwd = str(Path.cwd())
    if cwd not in sys.path and "" not in sys.path:
        sys.path.insert(0, cwd)
    try:
        return importlib.import_module(spec)
    except ModuleNotFoundError as exc:
        if exc.name and spec.startswith(exc.name):
            raise ControllerError(f"{where}: no module named {exc.name!r} (from {str(Path.cwd())!r} "
                                  f"or the installed packages)") from None
        raise ControllerError(f"{where}: importing {spec!r} failed: {type(exc).__name__}: {exc}") from None
    except Exception as exc:  # noqa: BLE001
        raise ControllerError(f"{where}: importing {spec!r} failed: {type(exc).__name__}: {exc}") from None


def user_class(law: str, where: str = "controller.law") -> type:
    """The class ``module:Class`` (or ``file.py:Class``) names."""
    spec, _, cls_name = law.rpartition(":")
    if not spec or not cls_name.isidentifier():
        raise ControllerError(f"{where}: {law!r} is not module:Class")
    module = _import_module(spec, where)
    cls = getattr(module, cls_name, None)
    if not isinstance(cls, type):
        raise ControllerError(f"{where}: {spec!r} has no class {cls_name!r}")
    return cls


def make_controller(law: str, cfg: Config, *, where: str = "controller.law",
                    members: tuple[str, ...] = FLIGHT_MEMBERS + ("update_attitude",)) -> Controller:
    """The controller ``law`` names, built from ``cfg`` (its gains: docs/comparison.md).
    ``members``: what the caller will call (a flight needs ``FLIGHT_MEMBERS`` only)."""
    if law in BUILTIN:
        return _builtin(law, cfg)
    if ":" not in law:
        raise ControllerError(f"{where}: unknown controller {law!r} (known: {', '.join(CONTROLLERS)}; "
                              f"or module:Class for your own)")
    cls = user_class(law, where)
    build: Callable = getattr(cls, "from_config", None) or cls
    try:
        ctrl = build(cfg)
    except Exception as exc:  # noqa: BLE001 - the user's constructor: its error, in one line
        raise ControllerError(f"{where}: {law} could not be built from the config: "
                              f"{type(exc).__name__}: {exc}") from None
    missing = missing_members(ctrl, members)
    if missing:
        raise ControllerError(f"{where}: {law} is not a controller: it lacks {', '.join(missing)} "
                              f"(offboard.control.base.Controller)")
    return ctrl


def flight_controller(cfg: Config) -> Controller:
    """The controller a flight runs: ``cfg.controller.law``, with what a flight calls."""
    return make_controller(cfg.controller.law, cfg, members=FLIGHT_MEMBERS)
