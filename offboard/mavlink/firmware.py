"""Where the autopilot's SITL firmware is: an explicit path (``--sitl-binary``), else the
environment (``OFFBOARD_ARDUPILOT_SITL``, ``OFFBOARD_PX4_SITL``), else ``../shared/sitl/...``
beside the repository (a clone at ``/X/main`` looks in ``/X/shared/sitl``), else beside the
current working directory. Not found: :class:`SitlNotFound`, one line naming every path tried.

No processes here (``offboard.lab.sitl`` starts them); :mod:`offboard.mavlink.px4_events`
reads the event metadata that ships beside PX4's binary.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Mapping, Optional


Autopilot = Literal["ardupilot", "px4"]

REPO_ROOT = Path(__file__).resolve().parents[2]  # the clone (installed: the site-packages folder)
ENV_BINARY: dict[str, str] = {"ardupilot": "OFFBOARD_ARDUPILOT_SITL", "px4": "OFFBOARD_PX4_SITL"}
# relative to the folder that holds the clone (the clone's parent)
SHARED_BINARY: dict[str, Path] = {"ardupilot": Path("shared/sitl/arducopter"), "px4": Path("shared/sitl/px4/bin/px4")}
LABEL: dict[str, str] = {"ardupilot": "ArduPilot SITL", "px4": "PX4 SITL"}


class SitlError(Exception):
    """A SITL could not be found, started or stopped (one line)."""


class SitlNotFound(SitlError):
    """No firmware binary where it was looked for (the message names every path tried)."""


@dataclass(frozen=True)
class BinaryChoice:
    autopilot: Autopilot
    path: Path
    source: str  # how it was found: "--sitl-binary", "$OFFBOARD_...", "beside the repository", ...


def why_unusable(p: Path) -> Optional[str]:
    """None when ``p`` is an executable file, else why not."""
    if not p.exists():
        return "no such file"
    if not p.is_file():
        return "not a file"
    if not os.access(p, os.X_OK):
        return "not executable"
    return None


def binary_candidates(autopilot: Autopilot, explicit: Optional[str] = None, *,
                      env: Optional[Mapping[str, str]] = None, repo_root: Optional[Path] = None,
                      cwd: Optional[Path] = None) -> list[tuple[str, Path]]:
    """Where :func:`find_binary` looks, in order: an explicit path alone, else the environment
    variable alone, else the shared folder beside the repository and beside the working
    directory (a path is tried once)."""
    env = os.environ if env is None else env
    if explicit:
        return [("--sitl-binary", Path(explicit).expanduser())]
    var = ENV_BINARY[autopilot]
    if env.get(var):
        return [(f"${var}", Path(env[var]).expanduser())]
    rel = SHARED_BINARY[autopilot]
    out: list[tuple[str, Path]] = []
    for source, base in (("beside the repository", (repo_root or REPO_ROOT).parent),
                         ("beside the working directory", (cwd or Path.cwd()).parent)):
        p = (base / rel).resolve()
        if all(p != q for _, q in out):
            out.append((source, p))
    return out


def find_binary(autopilot: Autopilot, explicit: Optional[str] = None, *, env: Optional[Mapping[str, str]] = None,
                repo_root: Optional[Path] = None, cwd: Optional[Path] = None) -> BinaryChoice:
    """The firmware binary (see :func:`binary_candidates`); :class:`SitlNotFound` otherwise.
    PX4 also needs ``run.sh`` two folders up from ``bin/px4``."""
    tried = []
    for source, path in binary_candidates(autopilot, explicit, env=env, repo_root=repo_root, cwd=cwd):
        why = why_unusable(path)
        if why is None and autopilot == "px4":
            run_sh = px4_run_script(path)
            if not run_sh.is_file():
                why = f"no {run_sh}"
        if why is None:
            return BinaryChoice(autopilot, path, source)
        tried.append(f"{path} ({source}: {why})")
    var = ENV_BINARY[autopilot]
    hint = ("" if explicit else f" (unset ${var} to look beside the repository)" if (env or os.environ).get(var)
            else f"; pass --sitl-binary PATH or set ${var}")
    raise SitlNotFound(f"{LABEL[autopilot]} binary not found: tried {', '.join(tried)}{hint}")


def px4_run_script(px4_binary: Path) -> Path:
    """``.../px4/bin/px4`` -> ``.../px4/run.sh``."""
    return Path(px4_binary).parent.parent / "run.sh"
