"""Stability margins at the plant input against independent computations."""

import math

import control
import numpy as np
import pytest

from fpcontrol.verify import margins as M


def _siso_loop(A, B, C, discrete=False):
    return np.asarray(A, float), np.asarray(B, float), np.asarray(C, float), np.zeros((1, 1))


def test_scalar_loop_known_gain_and_phase_margin():
    """L(s) = k / (s (s+1) (s+2)): phase crossover at sqrt(2) rad/s, GM = 6/k exactly
    (Routh); the phase margin solved by hand from |L(jw)| = 1."""
    k = 2.0
    sys = control.ss(control.tf([k], [1, 3, 2, 0]))
    A, B, C, D = (np.asarray(x, float) for x in (sys.A, sys.B, sys.C, sys.D))
    up, down = M.gain_margin_by_eigenvalues(A, B, C, D, discrete=False)
    assert up == pytest.approx(3.0, rel=2e-4)  # bisection to 1e-4 in log
    assert down == math.inf
    # |L(jw)| = 1  <=>  w^2 (w^2 + 1)(w^2 + 4) = k^2; solve the cubic in w^2
    roots = np.roots([1, 5, 4, -k * k])
    w2 = float(roots[np.argmin(np.abs(roots.imag) + (roots.real < 0))].real)
    wc = math.sqrt(w2)
    pm_hand = 180.0 - math.degrees(math.pi / 2 + math.atan(wc) + math.atan(wc / 2))
    pm, w = M._phase_margin(A, B, C, D, discrete=False, dt=None)
    assert pm == pytest.approx(pm_hand, abs=1e-6) and w == pytest.approx(wc, rel=1e-8)
    # and python-control agrees on this well-conditioned loop
    gm_c, pm_c, *_ = control.stability_margins(sys)
    assert gm_c == pytest.approx(3.0, rel=1e-6) and pm_c == pytest.approx(pm_hand, abs=1e-6)


def test_discrete_loop_with_delay_against_frequency_sweep():
    """A sampled integrator with a one-sample delay, L(z) = k T / ((z - 1) z): its
    stability limit k T = 1 (Jury) and its phase margin from a brute-force sweep."""
    T, k = 0.01, 40.0
    A, B = np.array([[1.0]]), np.array([[T]])
    ctrl = M.ControllerSS(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[-k]]))
    AL, BL, CL, DL = M.loop_at_input(A, B, ctrl, discrete=True, delay_samples=1)
    up, _ = M.gain_margin_by_eigenvalues(AL, BL, CL, DL, discrete=True)
    assert up == pytest.approx(1.0 / (k * T), rel=2e-4)
    w = np.linspace(1e-3, math.pi / T * 0.999, 2_000_001)
    z = np.exp(1j * w * T)
    L = k * T / ((z - 1) * z)
    i = np.argmin(np.abs(np.abs(L) - 1))
    pm_sweep = 180 - abs(math.degrees(np.angle(L[i])))
    pm, _ = M._phase_margin(AL, BL, CL, DL, discrete=True, dt=T)
    assert pm == pytest.approx(pm_sweep, abs=1e-3)  # sweep resolution


def test_siso_disk_margin_is_two_over_peak_of_s_minus_t():
    sys = control.ss(control.tf([2.0], [1, 3, 2, 0]))
    A, B, C, D = (np.asarray(x, float) for x in (sys.A, sys.B, sys.C, sys.D))
    alpha, dgm, dpm, _ = M.disk_margin(A, B, C, D, discrete=False)
    w = np.logspace(-3, 3, 200001)
    L = 2.0 / (1j * w * (1j * w + 1) * (1j * w + 2))
    S, T = 1 / (1 + L), L / (1 + L)
    assert alpha == pytest.approx(2.0 / np.max(np.abs(S - T)), rel=1e-4)  # grid refinement
    dm_c, dgm_c, dpm_c = control.disk_margins(sys, w[::100])
    assert alpha == pytest.approx(dm_c, rel=1e-3) and dgm == pytest.approx(dgm_c, rel=1e-3)


def test_mimo_disk_margin_matches_python_control():
    """python-control's docstring example (a 2x2 loop), computed with slycot's ab13md."""
    P = control.ss([[0, 10], [-10, 0]], np.eye(2), [[1, 10], [-10, 1]], 0)
    K = control.ss([], [], [], [[1, -2], [0, 1]])
    L = P * K
    omega = np.logspace(-1, 3, 1001)
    dm_c, dgm_c, dpm_c = control.disk_margins(L, omega)
    AL, BL, CL, DL = (np.asarray(x, float) for x in (L.A, L.B, L.C, L.D))
    alpha, dgm, dpm, _ = M.disk_margin(AL, BL, CL, DL, discrete=False, omega=omega)
    assert alpha == pytest.approx(dm_c, rel=1e-3)  # two optimizers of the same D-scaled bound
    assert dgm == pytest.approx(dgm_c, rel=1e-2) and dpm == pytest.approx(dpm_c, rel=1e-2)


def test_mu_bound_against_ab13md():
    from slycot import ab13md

    rng = np.random.default_rng(4)
    for _ in range(5):
        Mx = rng.normal(size=(4, 4)) + 1j * rng.normal(size=(4, 4))
        ref = ab13md(Mx, np.ones(4, dtype=int), 2 * np.ones(4, dtype=int))[0]
        assert M._mu(Mx) == pytest.approx(ref, rel=1e-3)


def test_loop_at_a_time_matches_frequency_domain_formula():
    """Channel j broken, others closed: l_j = L_jj - L_jr (I + L_rr)^-1 L_rj, evaluated from
    the MIMO frequency response, against the state-space closing."""
    rng = np.random.default_rng(5)
    A = rng.normal(size=(5, 5)) - 3 * np.eye(5)
    B = rng.normal(size=(5, 3))
    K = rng.normal(size=(3, 5)) * 0.3
    ctrl = M.ControllerSS(np.zeros((0, 0)), np.zeros((0, 5)), np.zeros((3, 0)), -K)
    AL, BL, CL, DL = M.loop_at_input(A, B, ctrl, discrete=False)
    for j in range(3):
        a, b, c, d = M._close_others(AL, BL, CL, DL, j)
        r = [i for i in range(3) if i != j]
        for w in (0.1, 1.0, 7.0):
            Lw = CL @ np.linalg.solve(1j * w * np.eye(5) - AL, BL)
            lj = Lw[j, j] - Lw[j, r] @ np.linalg.solve(np.eye(2) + Lw[np.ix_(r, r)], Lw[r, j])
            ss = (c @ np.linalg.solve(1j * w * np.eye(5) - a, b))[0, 0]
            assert ss == pytest.approx(lj, rel=1e-10)


def test_table1_margins_and_a_destabilizing_gain():
    from conftest import ROOT

    from fpcontrol.controllers.synthesis import synthesize
    from fpcontrol.design import load_design

    d = load_design(ROOT / "designs" / "zhu2018_table1.toml")
    cs = synthesize(d, mpc=False, nmpc=False)
    m = M.loop_margins(cs.plant, cs["dlqr"], discrete=True, delay_samples=1,
                       input_scale=d.interface.input_limits)
    assert m.stable and 6 < m.gain_margin_db < 40 and 30 < m.phase_margin_deg < 90
    assert 0.5 < m.disk_margin < 2
    # every loop-at-a-time margin bounds the MIMO disk-based ones from above
    assert m.gain_margin_db >= m.disk_gain_margin_db - 1e-6
    assert m.phase_margin_deg >= m.disk_phase_margin_deg - 1e-6
    # the closed loop at the reported upward margin is at the edge of stability
    bad = M.loop_margins(cs.plant, -cs["dlqr"].K, discrete=True, delay_samples=1)
    assert not bad.stable and bad.requirement_value("min_gain_margin_db")[0] == 0.0
