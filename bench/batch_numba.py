"""The batch physics two ways, measured in the same run: numpy over draws (``BatchPlant``)
and a numba prototype of the same RK4 step (rotors with lag, held input, no ground).

    pip install numba && python bench/batch_numba.py [DRAWS]

Evidence for the choice of the batch path, not a part of it: numba is no dependency of the
project. Prints the aggregate real-time factor of each on one core (simulated seconds per wall
second, all draws together), the fused single plant beside them, and whether each agrees with
the reference integrator to the last bit.
"""

import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

try:
    import numba
except ImportError:
    sys.exit("bench/batch_numba.py: needs numba (pip install numba)")

from offboard.config import load_config
from sim_bridge.physics.batch import BatchPlant
from sim_bridge.physics.plant import initial_x, make_plant

ROOT = Path(__file__).resolve().parent.parent


@numba.njit(inline="always")
def _deriv(t, x, u, mass, inertia, g, lo, hi, k, A, var_idx, var_a, var_w, var_ph, fd, td, d):
    """``dynamics.derivative`` with the motors on and a lag, into ``d`` (no drag)."""
    m, jx, jy, jz = mass, inertia[0], inertia[1], inertia[2]
    for i in range(var_idx.shape[0]):
        dv = var_a[i] * math.sin(var_w[i] * t + var_ph[i])
        if var_idx[i] == 0:
            m += dv
        elif var_idx[i] == 1:
            jx += dv
        elif var_idx[i] == 2:
            jy += dv
        else:
            jz += dv
    w0, w1, w2, w3 = x[13] * x[13], x[14] * x[14], x[15] * x[15], x[16] * x[16]
    F = A[0, 0] * w0 + A[0, 1] * w1 + A[0, 2] * w2 + A[0, 3] * w3
    tx = A[1, 0] * w0 + A[1, 1] * w1 + A[1, 2] * w2 + A[1, 3] * w3
    ty = A[2, 0] * w0 + A[2, 1] * w1 + A[2, 2] * w2 + A[2, 3] * w3
    tz = A[3, 0] * w0 + A[3, 1] * w1 + A[3, 2] * w2 + A[3, 3] * w3
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    wx, wy, wz = x[10], x[11], x[12]
    b3x = 2.0 * (qx * qz + qw * qy)
    b3y = 2.0 * (qy * qz - qw * qx)
    b3z = 1.0 - 2.0 * (qx * qx + qy * qy)
    d[0], d[1], d[2] = x[3], x[4], x[5]
    d[3] = (-F * b3x + fd[0]) / m
    d[4] = (-F * b3y + fd[1]) / m
    d[5] = g + (-F * b3z + fd[2]) / m
    d[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    d[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    d[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
    d[9] = 0.5 * (qw * wz + qx * wy - qy * wx)
    d[10] = ((jy - jz) * wy * wz + tx + td[0]) / jx
    d[11] = ((jz - jx) * wz * wx + ty + td[1]) / jy
    d[12] = ((jx - jy) * wx * wy + tz + td[2]) / jz
    for i in range(4):
        d[13 + i] = k * (min(max(u[i], lo), hi) - x[13 + i])


@numba.njit
def _run(X, U, steps, dt, mass, inertia, g, lo, hi, k, A, var_idx, var_a, var_w, var_ph, fd, td):
    """``steps`` RK4 steps (``rk4_step_reference``) of every draw j: X[j] in place."""
    k1, k2, k3, k4, xs = np.empty(17), np.empty(17), np.empty(17), np.empty(17), np.empty(17)
    h2, d6 = 0.5 * dt, dt / 6.0
    for j in range(X.shape[0]):
        x, u, t = X[j], U[j], 0.0
        m, J, va, f, tq = mass[j], inertia[j], var_a[j], fd[j], td[j]
        for _ in range(steps):
            _deriv(t, x, u, m, J, g, lo, hi, k, A, var_idx, va, var_w, var_ph, f, tq, k1)
            for i in range(17):
                xs[i] = x[i] + h2 * k1[i]
            _deriv(t + h2, xs, u, m, J, g, lo, hi, k, A, var_idx, va, var_w, var_ph, f, tq, k2)
            for i in range(17):
                xs[i] = x[i] + h2 * k2[i]
            _deriv(t + h2, xs, u, m, J, g, lo, hi, k, A, var_idx, va, var_w, var_ph, f, tq, k3)
            for i in range(17):
                xs[i] = x[i] + dt * k3[i]
            _deriv(t + dt, xs, u, m, J, g, lo, hi, k, A, var_idx, va, var_w, var_ph, f, tq, k4)
            for i in range(17):
                x[i] = x[i] + d6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            nq = math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
            for i in range(6, 10):
                x[i] /= nq
            t += dt


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1024
    steps, dt = 1000, 1e-3
    cfg = load_config(ROOT / "config" / "default.yaml", ["sim.initial.pos_ned_m=[0, 0, -5]", "sim.ground=false"])
    p = make_plant(cfg).p
    x0 = np.array(initial_x(cfg))
    U = x0[13] * (1.0 + 0.01 * np.random.default_rng(0).standard_normal((n, 4)))  # about hover
    var = np.array([v[1:] for v in p.variations]).reshape(-1, 3)
    args = (np.full(n, p.mass_kg), np.tile(p.inertia, (n, 1)), p.gravity_m_s2, p.rotor_min, p.rotor_max,
            1.0 / p.motor_tau_s, np.array(p.alloc), np.array([v[0] for v in p.variations], dtype=np.int64),
            np.tile(var[:, 0], (n, 1)), var[:, 1].copy(), var[:, 2].copy(),
            np.tile(p.force_dist_ned, (n, 1)), np.tile(p.torque_dist_frd, (n, 1)))
    _run(np.tile(x0, (n, 1)), U, 1, dt, *args)  # compile

    def numba_run():
        X = np.tile(x0, (n, 1))
        t0 = time.perf_counter()
        _run(X, U, steps, dt, *args)
        return time.perf_counter() - t0, X

    def numpy_run():
        b = BatchPlant([p] * n, [x0.tolist()] * n, False)
        b.set_input(U.T)
        t0 = time.perf_counter()
        for _ in range(steps):
            b.step(dt)
        return time.perf_counter() - t0, b.x.T

    def fused_run():
        q = make_plant(cfg)
        q.set_input(U[0].tolist())
        t0 = time.perf_counter()
        for _ in range(steps):
            q.step(dt)
        return time.perf_counter() - t0, None

    rtf = {"numba": [], "numpy (BatchPlant)": [], "fused single plant": []}
    for _ in range(3):
        w, Xn = numba_run()
        rtf["numba"].append(n * steps * dt / w)
        w, Xp = numpy_run()
        rtf["numpy (BatchPlant)"].append(n * steps * dt / w)
        w, _ = fused_run()
        rtf["fused single plant"].append(steps * dt / w)
    print(f"rotors with lag, 1 kHz, {n} draws, median of 3, one core; load average %.2f %.2f %.2f" % os.getloadavg())
    for name, v in rtf.items():
        print(f"  {name:<20} aggregate x{statistics.median(v):7.0f}")
    for j in range(3):
        q = make_plant(cfg, reference=True)
        q.set_input(U[j].tolist())
        for _ in range(steps):
            q.step(dt)
        print(f"  draw {j}: numba == reference {Xn[j].tolist() == q.x}, numpy == reference {Xp[j].tolist() == q.x}")

if __name__ == "__main__":
    main()
