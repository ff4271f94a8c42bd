"""PNG figures in the spirit of the paper's Figures 1 to 4 (matplotlib, headless).

Input is the column dict of a log (``logio.read_csv`` or a ``Record``): t, pos, ref_pos, q, q_d,
torque, thrust_n, K_hat, n_hat, e_pos, e_att, s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def have_matplotlib() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def flight_rows(cols: dict) -> dict:
    """The rows a flight's figures show: the TAKEOFF and FLY cycles with a controller output
    (the figures ``fly`` and ``demo`` write, the same from ``offboard plot flight.csv``); a
    log without a phase column (``simulate.csv``) whole. Reads the ``phase`` code column
    (``offboard.core.mission_types.PHASE_CODE``), so logs of every version are read alike."""
    if "phase" not in cols:
        return cols
    from offboard.core.mission_types import PHASE_CODE, Phase

    ph = np.asarray(cols["phase"], dtype=float)
    sel = np.isin(ph, [PHASE_CODE[Phase.TAKEOFF], PHASE_CODE[Phase.FLY]])
    if "e_pos" in cols:
        sel &= np.isfinite(np.asarray(cols["e_pos"], dtype=float)).all(axis=1)
    return {k: np.asarray(v)[sel] for k, v in cols.items()}


def _plt():
    try:
        import matplotlib
    except ImportError as exc:  # optional extra
        raise RuntimeError("plots need matplotlib: pip install '.[plots]'") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _euler_deg(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.degrees(np.stack([roll, pitch, yaw], axis=1))


def write_plots(cols: dict, out_dir: Path, title: str = "") -> list[Path]:
    """Write fig1_tracking.png, fig2_inputs.png, fig3_adaptive.png, fig4_errors_path.png."""
    plt = _plt()
    out_dir.mkdir(parents=True, exist_ok=True)
    a = {k: np.asarray(v, dtype=float) for k, v in cols.items() if np.asarray(v).dtype.kind not in "US"}
    t = a["t"]
    paths = []

    fig, ax = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    eul, eul_d = _euler_deg(a["q"]), _euler_deg(a["q_d"])
    for i, name in enumerate(("roll", "pitch", "yaw")):
        ax[i, 0].plot(t, eul[:, i], "b-", label="true")
        ax[i, 0].plot(t, eul_d[:, i], "r--", label="desired")
        ax[i, 0].set_ylabel(f"{name} [deg]")
    for i, name in enumerate(("north", "east", "altitude")):
        sgn = -1.0 if i == 2 else 1.0  # NED down -> altitude up, as the paper draws it
        ax[i, 1].plot(t, sgn * a["pos"][:, i], "b-", label="true")
        ax[i, 1].plot(t, sgn * a["ref_pos"][:, i], "r--", label="reference")
        ax[i, 1].set_ylabel(f"{name} [m]")
    ax[0, 0].legend(loc="best")
    ax[2, 0].set_xlabel("t [s]")
    ax[2, 1].set_xlabel("t [s]")
    fig.suptitle(f"Attitude and position tracking {title}")
    paths.append(_save(fig, out_dir / "fig1_tracking.png", plt))

    fig, ax = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    for i in range(3):
        ax[i].plot(t, a["torque"][:, i], "r-")
        ax[i].set_ylabel(f"tau_{i + 1} [N m]")
    ax[3].plot(t, a["thrust_n"], "b-")
    ax[3].set_ylabel("F [N]")
    ax[3].set_xlabel("t [s]")
    fig.suptitle(f"Torques and total thrust {title}")
    paths.append(_save(fig, out_dir / "fig2_inputs.png", plt))

    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    _three(ax[0], t, a["K_hat"], ("k1", "k2", "k3"))
    ax[0].set_ylabel("K_hat")
    _three(ax[1], t, a["n_hat"], ("n_x", "n_y", "n_z"))
    ax[1].set_ylabel("n_hat")
    ax[1].set_xlabel("t [s]")
    fig.suptitle(f"Adaptive gains {title}")
    paths.append(_save(fig, out_dir / "fig3_adaptive.png", plt))

    fig = plt.figure(figsize=(12, 8))
    ax1 = fig.add_subplot(2, 2, 1)
    _three(ax1, t, a["e_pos"], ("north", "east", "down"))
    ax1.set_ylabel("position error e_p [m]")
    ax2 = fig.add_subplot(2, 2, 3)
    ax2.semilogy(t, np.maximum(np.linalg.norm(a["e_att"], axis=1), 1e-12), label="|e|")
    ax2.semilogy(t, np.maximum(np.linalg.norm(a["s"], axis=1), 1e-12), label="|s|")
    ax2.set_xlabel("t [s]")
    ax2.set_ylabel("attitude error |e|, sliding variable |s|")
    ax2.legend()
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    ax3.plot(a["pos"][:, 0], a["pos"][:, 1], -a["pos"][:, 2], "b-", label="true")
    ax3.plot(a["ref_pos"][:, 0], a["ref_pos"][:, 1], -a["ref_pos"][:, 2], "r--", label="reference")
    ax3.set_xlabel("north [m]")
    ax3.set_ylabel("east [m]")
    ax3.set_zlabel("altitude [m]")
    ax3.set_box_aspect(None, zoom=0.85)  # room for the z label inside the figure
    ax3.legend()
    fig.suptitle(f"Errors and 3-D path {title}")
    paths.append(_save(fig, out_dir / "fig4_errors_path.png", plt))
    return paths


# three components of one vector: different dashes and markers, so that equal components
# (K_hat's three gains often are) stay distinguishable instead of hiding one another
_STYLES = ({"ls": "-", "lw": 2.2}, {"ls": "--", "lw": 1.6, "marker": "o", "markevery": 0.1, "ms": 4},
           {"ls": ":", "lw": 1.6, "marker": "x", "markevery": (0.05, 0.1), "ms": 5})


def _three(ax, t, values, names) -> None:
    for i, (name, style) in enumerate(zip(names, _STYLES)):
        ax.plot(t, values[:, i], label=name, **style)
    ax.legend(loc="best")


def _save(fig, path: Path, plt) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
