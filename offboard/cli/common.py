"""What the commands share: exit codes, the one-line user error, the parser that raises it,
``--config``/``--set``, the bundled presets, the output folder, and the summary printout.

User mistakes (bad file, key, value, URL) are one line on stderr and exit code 2;
a flight that misses its acceptance bounds exits 1.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from offboard.config import defaults_note, load_config


EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(Exception):
    """A user mistake that is not in a config file; one line."""


class Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse's own code), no usage dump
        raise UsageError(message)


def out_dir(path: str | None, option: str = "--out") -> Path | None:
    """The output folder of a command, checked and created before any work: a path that is
    a file, or a folder that cannot be created or written, is a UsageError naming the option."""
    if path is None:
        return None
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{option} {path}: exists and is not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot create the folder ({exc.strerror or exc})") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {path}: folder is not writable")
    return p


def wrote(out: Path, quiet: bool = False) -> None:
    """The last line of a command that wrote files: where they are."""
    if not quiet:
        print(f"offboard: files in {out}/", file=sys.stderr, flush=True)


def add_config_args(p: argparse.ArgumentParser, default: str | None = "config/default.yaml") -> None:
    p.add_argument("--config", default=default, help="preset YAML (default: %(default)s)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one key, e.g. --set attitude.gamma1=12 (repeatable)")


def add_controller_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controller", default=None, metavar="NAME",
                   help="the controller flown (= controller.law): a built-in name (`offboard controllers` "
                        "lists them) or module:Class / file.py:Class for your own (docs/controllers.md)")


def choose_controller(cfg, law: str | None, origin: str, *, attitude_only: bool = False):
    """``cfg`` with ``controller.law`` set to ``law`` (``--controller``; the gain rule does not
    read it, so a typed replace after loading changes nothing else), and that controller
    built once now, so that a name that is not one, a module that does not import or a class
    that is not a controller is one line (exit 2) before anything starts. ``origin``: the
    preset, named in the error when the law comes from it."""
    from dataclasses import replace

    from offboard.controllers import FLIGHT_MEMBERS, ControllerError, make_controller

    if law is not None:
        cfg = replace(cfg, controller=replace(cfg.controller, law=law))
    members = FLIGHT_MEMBERS + (("update_attitude",) if attitude_only else ())
    try:
        make_controller(cfg.controller.law, cfg, where="--controller" if law is not None else
                        f"{origin}: controller.law", members=members)
    except ControllerError as exc:
        raise UsageError(str(exc)) from None
    return cfg


def resolve_config(path: str) -> Path:
    """A config path as given, else one of the bundled presets: ``config/NAME`` of the
    repository, or of the installed package (``offboard.presets`` is the repository's
    ``config/``, shipped as package data), so that `offboard` works from any folder."""
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    bundled = Path(__file__).resolve().parents[2] / path
    if bundled.exists():
        return bundled
    parts = p.parts[1:] if p.parts[:1] == ("config",) else p.parts
    if parts:
        try:
            from importlib.resources import files

            shipped = Path(str(files("offboard.presets").joinpath(*parts)))
            if shipped.exists():
                return shipped
        except (ModuleNotFoundError, TypeError):
            pass
    return p


def load_preset(config: str, overrides: list[str]):
    """``--config`` with ``--set``: the validated Config; a note on stderr when the file
    starts from the built-in defaults (no ``extends:``)."""
    path = resolve_config(config)
    note = defaults_note(path)
    if note:
        print(f"offboard: note: {note}", file=sys.stderr)
    return load_config(path, overrides)


def fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def print_summary(fig: dict) -> None:
    rows = [
        ("position RMSE (whole run)", "pos_rmse_m", "m"),
        ("position RMSE (settled)", "pos_rmse_settled_m", "m"),
        ("final position error", "final_pos_err_m", "m"),
        ("steady altitude offset", "alt_offset_settled_m", "m"),
        ("attitude error max (settled)", "att_err_max_settled", "|vec q_e|"),
        ("reaching time |s| < threshold", "reach_time_s", "s"),
        ("paper bound (eq. t9)", "reach_time_bound_s", "s"),
        ("torque total variation", "torque_tv", "N m/s"),
        ("K_hat max / n_hat max", None, ""),
        ("saturated fraction", "saturated_fraction", ""),
        ("NaN", "nan", ""),
        ("simulated / wall", None, ""),
    ]
    for label, key, unit in rows:
        if key is None and label.startswith("K_hat"):
            val = f"{fmt(fig['K_hat_max'])} / {fmt(fig['n_hat_max'])}"
        elif key is None:
            val = f"{fmt(fig['sim_s'])} s / {fmt(fig['wall_s'])} s (x{fmt(fig['real_time_factor'])})"
        else:
            val = f"{fmt(fig[key])} {unit}".rstrip()
        print(f"  {label:<32} {val}")
    print(f"  {'accepted':<32} {fig['accepted']}")
