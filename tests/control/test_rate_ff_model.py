"""D21: the rate feed-forward from the position law's own derivative along the model
(attitude.rate_ff: model), checked against finite differences of the law."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from offboard.config import load_config
from offboard.control.position import AdaptiveBackstepping
from offboard.core.params import PositionGains


def _model_acc(F, q, d_hat, mass, g):
    w, x, y, z = q
    b3 = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    return np.array([0.0, 0.0, g]) - F / mass * b3 + np.asarray(d_hat)


@pytest.mark.parametrize("law,approach", [("backstepping", None), ("paper", None), ("backstepping", 1.0)])
def test_force_rate_matches_finite_differences_of_the_law(law, approach):
    """f_dot along the model with the thrust and attitude frozen; with ``approach`` D18
    scales e_p (the scale's own rate is part of f_dot)."""
    rng = np.random.default_rng(3)
    mass, g, F = 3.0, 9.8, 31.0
    gains = PositionGains(law=law, m=(1.5, 1.2, 1.9), n_hat0=(2.0, 1.7, 2.5), stiffness=(1.0, 0.8, 1.6),
                          eta=(0.0, 0.0, 0.0), bias_enabled=True, bias_gamma=(2.5, 2.0, 3.9), bias_max_m_s2=50.0,
                          tilt_max_deg=89.0, approach_speed_m_s=approach)
    q = np.array([0.97, 0.12, -0.18, 0.1])
    q /= np.linalg.norm(q)
    p, v = rng.normal(size=3) * (3.0 if approach else 0.3), rng.normal(size=3) * 0.5
    pd, vd, ad, jd = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    d_hat = rng.normal(size=3) * 0.2

    c0 = AdaptiveBackstepping(gains, mass, g, 100.0)
    c0.d_hat = list(d_hat)
    e_v = np.array(c0.step_raw(p.tolist(), v.tolist(), q.tolist(), pd.tolist(), vd.tolist(), ad.tolist(), 0.0, 0.0)[6])

    def law_at(h):
        """The law's force at time h along the model with the thrust and attitude frozen
        (second-order Taylor in h of the states), and d_hat advanced by its own law."""
        c = AdaptiveBackstepping(gains, mass, g, 100.0)
        a = _model_acc(F, q, d_hat, mass, g)
        ph, vh = p + v * h + 0.5 * a * h * h, v + a * h
        pdh, vdh, adh = pd + vd * h + 0.5 * ad * h * h, vd + ad * h + 0.5 * jd * h * h, ad + jd * h
        c.d_hat = list(d_hat + h * np.array(gains.bias_gamma) * e_v)  # d_hat_dot = gamma e_v (the law's e_v)
        out = c.step_raw(ph.tolist(), vh.tolist(), q.tolist(), pdh.tolist(), vdh.tolist(), adh.tolist(), 0.0, 0.0)
        return np.array(out[4]), out

    h = 1e-5
    fd = (law_at(h)[0] - law_at(-h)[0]) / (2 * h)
    c = AdaptiveBackstepping(gains, mass, g, 100.0)
    c.d_hat = list(d_hat)
    out = c.step_raw(p.tolist(), v.tolist(), q.tolist(), pd.tolist(), vd.tolist(), ad.tolist(), 0.0, 0.0)
    c.d_hat = list(d_hat)  # step_raw with dt 0 leaves it; the derivative is taken at this d_hat
    if approach:
        assert c._ep_scale < 0.5  # really scaled
    got = np.array(c.force_rates(v.tolist(), q.tolist(), [0.0, 0.0, 0.0], vd.tolist(), ad.tolist(), jd.tolist(),
                                 [0.0, 0.0, 0.0], out[6], F)[0])
    assert np.abs(got).max() > 1.0  # not trivially zero
    np.testing.assert_allclose(got, fd, rtol=1e-5, atol=1e-5)


def test_on_the_reference_it_is_the_flat_feed_forward():
    """At zero error and zero bias the feedback terms vanish: f_dot = -m j_d, what the flat
    feed-forward (rate_ff: flat) uses."""
    mass, g = 3.0, 9.8
    c = AdaptiveBackstepping(dataclasses.replace(PositionGains(), bias_enabled=True), mass, g, 100.0)
    pd, vd, ad, jd = [1.0, 2.0, -3.0], [0.5, -0.2, 0.1], [0.3, 0.1, -0.2], [0.7, -0.4, 0.2]
    out = c.step_raw(pd, vd, [1.0, 0.0, 0.0, 0.0], pd, vd, ad, 0.0, 0.0)
    f = np.array(out[4])
    # the attitude and thrust that realise f exactly: then the model's acceleration is a_d
    F = float(np.linalg.norm(f))
    b3 = f / F
    q0 = np.sqrt(0.5 * (1 + b3[2]))
    q = [q0, -b3[1] / (2 * q0), b3[0] / (2 * q0), 0.0]
    sd = [0.2, 0.5, -0.1]
    f_dot, f_ddot = c.force_rates(vd, q, [0.0, 0.0, 0.0], vd, ad, jd, sd, out[6], F, float(b3 @ (-mass * np.array(jd))))
    np.testing.assert_allclose(f_dot, -mass * np.array(jd), atol=1e-9)
    # the second derivative: the snap, plus the feedback on the model's a_dot, which is zero
    # only if the thrust turns as the reference's jerk asks; here it does not turn (w = 0),
    # so the feedback answers the thrust vector's missing rotation: -c (a_dot - j_d) per axis
    g_ = c.g
    a_dot = -(float(b3 @ (-mass * np.array(jd))) / mass) * b3
    cc = [c.n_hat[i] + (0.0 if g_.law == "paper" else g_.m[i]) for i in range(3)]
    want = [-mass * (sd[i] - cc[i] * (a_dot[i] - jd[i])) for i in range(3)]
    np.testing.assert_allclose(f_ddot, want, atol=1e-9)


def test_second_derivative_matches_finite_differences_along_the_model():
    """f_ddot against central differences of f_dot along the model: the attitude turning
    with the body rate, the thrust changing at F_dot, the reference moving."""
    from offboard.core.geometry import q_mul

    rng = np.random.default_rng(5)
    mass, g = 3.0, 9.8
    gains = PositionGains(law="backstepping", m=(1.5, 1.2, 1.9), n_hat0=(2.0, 1.7, 2.5), stiffness=(1.0, 0.8, 1.6),
                          eta=(0.0, 0.0, 0.0), bias_enabled=True, bias_gamma=(2.5, 2.0, 3.9), bias_max_m_s2=50.0,
                          tilt_max_deg=89.0)
    q0 = np.array([0.97, 0.12, -0.18, 0.1])
    q0 /= np.linalg.norm(q0)
    w = np.array([0.4, -0.3, 0.2])
    F0, F_dot = 31.0, 4.0
    p, v = rng.normal(size=3) * 0.3, rng.normal(size=3) * 0.5
    pd, vd, ad, jd, sd = (rng.normal(size=3) for _ in range(5))
    d0 = rng.normal(size=3) * 0.2

    def state(h):
        """Second order in h: q turns at w (body), F at F_dot, the reference by its snap, d_hat by its law."""
        dq = np.concatenate([[np.cos(0.5 * np.linalg.norm(w) * h)], np.sin(0.5 * np.linalg.norm(w) * h) * w / np.linalg.norm(w)])
        q = q_mul(q0, dq)
        a = _model_acc(F0, q0, d0, mass, g)
        # a_dot at h = 0: the thrust axis turning and F changing (d_hat's rate left to the law)
        R_e3 = lambda qq: np.array([2 * (qq[1] * qq[3] + qq[0] * qq[2]), 2 * (qq[2] * qq[3] - qq[0] * qq[1]),
                                    1 - 2 * (qq[1] ** 2 + qq[2] ** 2)])
        e_v0 = v - (-np.array(gains.m) * (p - pd) + vd)
        a_dot = -(F_dot * R_e3(q0) + F0 * (R_e3(q_mul(q0, [np.cos(5e-7), *(np.sin(5e-7) * w / np.linalg.norm(w))])) - R_e3(q0)) / (1e-6 / np.linalg.norm(w))) / mass + np.array(gains.bias_gamma) * e_v0
        ph, vh = p + v * h + 0.5 * a * h * h, v + a * h + 0.5 * a_dot * h * h
        pdh, vdh = pd + vd * h + 0.5 * ad * h * h, vd + ad * h + 0.5 * jd * h * h
        adh, jdh = ad + jd * h + 0.5 * sd * h * h, jd + sd * h
        c = AdaptiveBackstepping(gains, mass, g, 100.0)
        dh = d0 + h * np.array(gains.bias_gamma) * e_v0
        c.d_hat = list(dh)
        out = c.step_raw(ph.tolist(), vh.tolist(), q.tolist(), pdh.tolist(), vdh.tolist(), adh.tolist(), 0.0, 0.0)
        c.d_hat = list(dh)
        return c.force_rates(vh.tolist(), q.tolist(), w.tolist(), vdh.tolist(), adh.tolist(), jdh.tolist(), sd.tolist(),
                             out[6], F0 + F_dot * h, F_dot)

    h = 1e-5
    fd = (np.array(state(h)[0]) - np.array(state(-h)[0])) / (2 * h)
    got = np.array(state(0.0)[1])
    assert np.abs(got).max() > 1.0
    # the gains' own change (e_v moves the bias rate) is second order in the frozen-gain
    # derivative: agreement to 1e-3 relative
    np.testing.assert_allclose(got, fd, rtol=2e-3, atol=2e-3)


def test_observer_finds_a_constant_disturbance():
    """The observer's d_hat against the disturbance of the plant it watches, integrated by
    scipy's solve_ivp (v_dot = g e3 - F R e3 / m + d): within 1 % after 2 s at w_o = 5."""
    from scipy.integrate import solve_ivp

    from offboard.control.position import AccelerationObserver

    mass, g, F = 3.0, 9.8, 28.0
    q = np.array([0.99, 0.05, -0.08, 0.0])
    q /= np.linalg.norm(q)
    d = np.array([0.4, -0.7, 0.3])
    acc = _model_acc(F, q, d, mass, g)
    sol = solve_ivp(lambda t, v: acc, (0.0, 3.0), [0.2, 0.0, -0.1], dense_output=True, rtol=1e-10, atol=1e-12)
    obs = AccelerationObserver(5.0, mass, g)
    dt = 0.004
    for k in range(int(3.0 / dt) + 1):
        est = obs.step(sol.sol(k * dt).tolist(), q.tolist(), F, dt)
        if k * dt >= 2.0:
            np.testing.assert_allclose(est, d, rtol=0.01, atol=0.005)


def test_model_feed_forward_is_the_default_and_keeps_the_noise_out():
    """The default preset's feed-forward; on noise_delay_10ms-like noise the filter's
    w_d_dot (wn^2 times the noise of q_d) is what saturated the rotors: with `model` the
    torque's variation is several times smaller than with `filter` in the same flight."""
    from sim_bridge.physics.closed_loop import run_closed_loop

    assert load_config("config/default.yaml").attitude.rate_ff == "model"
    sets = ["sim.initial.pos_ned_m=[4, 4, -1]", "sim.noise_pos_m=0.01", "sim.noise_vel_m_s=0.02",
            "sim.noise_att_rad=0.005", "sim.noise_rate_rad_s=0.01", "sim.delay_s=0.01"]
    tv = {}
    for mode in ("model", "filter"):
        cfg = load_config("config/default.yaml", sets + [f"attitude.rate_ff={mode}"])
        tv[mode] = run_closed_loop(cfg, duration_s=6.0).figures.torque_tv
    assert tv["model"] < 0.4 * tv["filter"]
