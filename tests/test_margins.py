"""Stability margins at the plant input against independent computations."""

import math

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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


def _ab13md(Mx):
    from slycot import ab13md

    m = Mx.shape[0]
    return ab13md(np.asarray(Mx, complex), np.ones(m, dtype=int), 2 * np.ones(m, dtype=int))[0]


def test_mu_bound_against_ab13md():
    rng = np.random.default_rng(4)
    for _ in range(5):
        Mx = rng.normal(size=(4, 4)) + 1j * rng.normal(size=(4, 4))
        # two minimizers of the same convex D-scaled bound; ab13md stops at its own tolerance
        assert M.mu_upper_bound(Mx).value == pytest.approx(_ab13md(Mx), rel=1e-6)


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


# ------------------------------------------------------------------ issue 11: scaling-invariant disk margins
@pytest.fixture(scope="module")
def shipped_loops():
    """(design, plant, verified controller) of every shipped design."""
    from conftest import DESIGNS

    from fpcontrol.controllers.synthesis import synthesize
    from fpcontrol.design import load_design

    out = {}
    for path in DESIGNS:
        d = load_design(path)
        cs = synthesize(d, mpc=False, nmpc=False)
        out[d.name] = (d, cs.plant, cs[d.requirements.controller])
    return out


def _python_control_alpha(m):
    """python-control's disk_margins (slycot ab13md on its own S) at the worst frequency."""
    AL, BL, CL, DL = m.loop
    L = control.ss(AL, BL, CL, DL, m.sample_time if m.form == "discrete" else 0)
    return float(control.disk_margins(L, np.array([m.disk_frequency_rad_s]))[0])


@pytest.mark.slow
def test_public_disk_margin_does_not_depend_on_input_units(shipped_loops):
    """Issue 11 reproducer: on zhu2018_table1, loop_margins(plant, dlqr, discrete=False,
    delay_samples=1) gave alpha = 0.0129 in SI units and 1.224 with the actuator limits as
    input_scale, python-control 1.23 — a disk margin over diagonal perturbations cannot
    depend on diagonal input scaling."""
    d, plant, ctrl = shipped_loops["zhu2018_table1"]
    si = M.loop_margins(plant, ctrl, discrete=False, delay_samples=1)
    scaled = M.loop_margins(plant, ctrl, discrete=False, delay_samples=1,
                            input_scale=d.interface.input_limits)
    assert si.disk_margin == pytest.approx(scaled.disk_margin, rel=1e-6)  # round-off only
    assert si.disk_margin > 1.0  # was 0.0129: the unscaled sigma-bar returned as a bound
    assert si.disk_bound_converged
    # the independent check at the worst frequency: slycot's ab13md on the balanced matrix
    assert si.disk_margin_ab13md == pytest.approx(si.disk_margin, rel=1e-6)
    # and python-control's disk_margins on the SI loop there
    assert _python_control_alpha(si) == pytest.approx(si.disk_margin, rel=1e-3)


def test_mu_bound_of_the_nearly_reducible_table1_matrix(shipped_loops):
    """At 0.2282 rad/s the Table I loop in SI units gives an S - I/2 whose off-diagonal
    entries span 25 decades (the z-torque channel is decoupled); the old bound fell back to
    the unscaled sigma-bar 77.5 where ab13md gives 0.5000. A perturbation of 1e-11 relative
    must not change the answer either."""
    d, plant, ctrl = shipped_loops["zhu2018_table1"]
    c = M.controller_state_space(ctrl, discrete=False, sample_time=ctrl.sample_time)
    AL, BL, CL, DL = M.loop_at_input(plant.A, plant.B, c, discrete=False, delay_samples=1,
                                     sample_time=ctrl.sample_time)
    F = M._freqresp(AL, BL, CL, DL, np.array([0.22820569395343682]), False, ctrl.sample_time)[0]
    Mx = np.linalg.inv(np.eye(6) + F) - 0.5 * np.eye(6)
    rng = np.random.default_rng(11)
    assert np.linalg.norm(Mx, 2) > 70.0  # the badly scaled matrix of the reproducer
    for X in (Mx, Mx * (1.0 + 1e-11 * rng.standard_normal(Mx.shape))):
        b = M.mu_upper_bound(X)
        assert b.converged and b.value == pytest.approx(_ab13md(X), rel=1e-6)
        assert b.value < 0.51 and b.unscaled > 70.0


@pytest.mark.slow
def test_every_shipped_design_disk_margin_with_and_without_input_scale(shipped_loops):
    for name, (d, plant, ctrl) in shipped_loops.items():
        for disc in (True, False):
            a = M.loop_margins(plant, ctrl, discrete=disc, delay_samples=d.requirements.delay_samples)
            b = M.loop_margins(plant, ctrl, discrete=disc, delay_samples=d.requirements.delay_samples,
                               input_scale=d.interface.input_limits)
            assert a.disk_margin == pytest.approx(b.disk_margin, rel=1e-6), (name, a.form)  # round-off
            assert a.disk_margin_ab13md == pytest.approx(a.disk_margin, rel=1e-6), (name, a.form)
            if disc:  # python-control on the loop that flies (one call of a few seconds each)
                assert _python_control_alpha(a) == pytest.approx(a.disk_margin, rel=1e-3), name


@pytest.fixture(scope="module")
def cubesat_loop(shipped_loops):
    d, plant, ctrl = shipped_loops["cubesat_docking"]
    c = M.controller_state_space(ctrl, discrete=True, sample_time=ctrl.sample_time)
    loop = M.loop_at_input(plant.discrete.A, plant.discrete.B, c, discrete=True, delay_samples=1)
    w = M._frequency_grid(loop[0], True, ctrl.sample_time, points=60)
    ref = M.disk_margin(*loop, discrete=True, dt=ctrl.sample_time, omega=w)
    return loop, ctrl.sample_time, w, ref


@settings(max_examples=12, deadline=None)
@given(st.lists(st.floats(min_value=-6.0, max_value=6.0), min_size=6, max_size=6))
def test_disk_margin_invariant_to_diagonal_input_scaling(cubesat_loop, exponents):
    """Random diagonal input scalings between 1e-6 and 1e6 (six inputs of the cubesat loop,
    on a fixed grid) leave alpha unchanged."""
    loop, dt, w, ref = cubesat_loop
    scale = 10.0 ** np.asarray(exponents)
    got = M.disk_margin(*loop, discrete=True, dt=dt, omega=w, scale=scale)
    assert got.alpha == pytest.approx(ref.alpha, rel=1e-6)  # the invariance tolerance
    assert got.frequency_rad_s == ref.frequency_rad_s


def test_closed_loop_damping_ratio_of_known_poles():
    """A continuous pair at -1 +- 3j has zeta = 1/sqrt(10); its zero-order-hold image at
    T = 0.1 s, exp(sT), maps back to the same zeta; a pure delay pole (z = 0) counts as 1."""
    A = np.array([[-1.0, 3.0], [-3.0, -1.0]])
    zeta, wn = M.closed_loop_damping(A, discrete=False)
    assert zeta == pytest.approx(1 / math.sqrt(10), rel=1e-12) and wn == pytest.approx(math.sqrt(10))
    from scipy.linalg import expm

    Ad = np.zeros((3, 3))
    Ad[:2, :2] = expm(A * 0.1)
    zeta_d, wn_d = M.closed_loop_damping(Ad, discrete=True, sample_time=0.1)
    assert zeta_d == pytest.approx(zeta, rel=1e-12) and wn_d == pytest.approx(wn, rel=1e-12)


def test_cubesat_dlqr_damping_is_measured(shipped_loops):
    """Issue 11: the cubesat's former dlqr rang with zeta = 0.096 (12.2 rad/s) and passed
    everything; the damping is now a measured margin the requirements can hold."""
    d, plant, ctrl = shipped_loops["cubesat_docking"]
    m = M.loop_margins(plant, ctrl, discrete=True, delay_samples=1)
    value, detail = m.requirement_value("min_damping_ratio")
    assert value == m.damping_ratio and "rad/s" in detail
    ev = np.linalg.eigvals(m.loop[0] - m.loop[1] @ m.loop[2])
    s = np.log(ev[np.abs(ev) > 1e-12].astype(complex)) / ctrl.sample_time
    assert value == pytest.approx(np.min(-s.real / np.abs(s)), rel=1e-12)
