"""One scaled Riccati solve (CARE or DARE) for every controller: LQR/LQI, the linear MPC's
terminal cost and the NMPC's terminal cost and roll-out gain.

The weights of this plant span ten decades, so the equation is solved in scaled
coordinates: with ``x = Tx x̃`` and ``u = Tu ũ`` (``Tx``, ``Tu`` diagonal, the Bryson maxima)

    Ã = Tx⁻¹ A Tx,  B̃ = Tx⁻¹ B Tu,  Q̃ = Tx Q Tx,  R̃ = Tu R Tu,

of order one; the solution is unscaled as ``K = Tu K̃ Tx⁻¹``, ``P = Tx⁻¹ P̃ Tx⁻¹``. The
solve goes through python-control (slycot when installed); a slycot warning about poor
scaling or a failure is retried with ``method="scipy"``. Every solution is then checked: the
relative Riccati residual in scaled coordinates must be below :data:`RICCATI_RTOL`, and the
closed loop ``A − B K`` (unscaled) must be strictly stable. Any failure is one
:class:`~fpcontrol.errors.SynthesisError` naming where and what to change.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import SynthesisError

__all__ = ["RiccatiSolution", "solve_riccati", "riccati_residual", "RICCATI_RTOL"]

#: Largest accepted relative Riccati residual (scaled problem). The solvers reach ~1e-13 on
#: the order-one scaled problems; 1e-8 leaves room for the ill-conditioned DARE of a fast
#: sample time without accepting a wrong solution.
RICCATI_RTOL = 1e-8


@dataclass(frozen=True)
class RiccatiSolution:
    """A checked Riccati solution in the caller's (unscaled) units.

    Parameters
    ----------
    K : (m, n) array
        Optimal gain, ``u = −K x``; input unit per state unit.
    P : (n, n) array
        Symmetric Riccati solution, cost per (state unit)².
    poles : (n,) complex array
        Eigenvalues of ``A − B K``: 1/s (continuous) or z (discrete).
    residual : float
        Relative residual of the equation in scaled coordinates (:func:`riccati_residual`).
    method : str
        The solver that produced it: ``"slycot"`` or ``"scipy"``.
    """

    K: np.ndarray
    P: np.ndarray
    poles: np.ndarray
    residual: float
    method: str


def riccati_residual(A, B, Q, R, P, *, discrete: bool) -> float:
    """Relative residual of the algebraic Riccati equation.

    ``CARE: AᵀP + PA − PBR⁻¹BᵀP + Q``; ``DARE: AᵀPA − P − AᵀPB (R + BᵀPB)⁻¹ BᵀPA + Q``; the
    Frobenius norm of the residual divided by the sum of the norms of the terms.

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array
    Q : (n, n) array
    R : (m, m) array
    P : (n, n) array
        The candidate solution.
    discrete : bool
        DARE instead of CARE.

    Returns
    -------
    float
    """
    A, B, Q, R, P = (np.asarray(M, dtype=float) for M in (A, B, Q, R, P))
    if discrete:
        G = R + B.T @ P @ B
        terms = [A.T @ P @ A, -P, -A.T @ P @ B @ np.linalg.solve(G, B.T @ P @ A), Q]
    else:
        terms = [A.T @ P, P @ A, -P @ B @ np.linalg.solve(R, B.T @ P), Q]
    res = sum(terms)
    return float(np.linalg.norm(res) / max(sum(np.linalg.norm(t) for t in terms), 1e-300))


def solve_riccati(A, B, Q, R, *, discrete: bool, state_scale=None, input_scale=None,
                  method: str | None = None, where: str = "design", name: str = "LQR") -> RiccatiSolution:
    """Solve the CARE or DARE of ``(A, B, Q, R)`` in scaled coordinates and check it.

    Parameters
    ----------
    A : (n, n) array
        State matrix (continuous, or discrete when ``discrete``).
    B : (n, m) array
        Input matrix.
    Q : (n, n) array
        State weight, positive semidefinite.
    R : (m, m) array
        Input weight, positive definite.
    discrete : bool
        DARE (``control.dlqr``) instead of CARE (``control.lqr``).
    state_scale : (n,) array, optional
        Characteristic magnitude of each state (``Tx``), state units; ones by default.
    input_scale : (m,) array, optional
        Characteristic magnitude of each input (``Tu``), input units; ones by default.
    method : {None, "slycot", "scipy"}
        Riccati solver; None tries python-control's default and falls back to scipy on a
        warning or failure.
    where : str
        Prefix of error messages (the design file).
    name : str
        What is being solved, for messages (``"dlqr"``, ``"MPC terminal cost"``).

    Returns
    -------
    RiccatiSolution

    Raises
    ------
    SynthesisError
        The solve fails with every method, the residual exceeds :data:`RICCATI_RTOL`, or
        the closed loop is not strictly stable.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, m = B.shape
    xs = np.ones(n) if state_scale is None else np.asarray(state_scale, dtype=float).reshape(n)
    us = np.ones(m) if input_scale is None else np.asarray(input_scale, dtype=float).reshape(m)
    Tx, Tu, Tx_inv = np.diag(xs), np.diag(us), np.diag(1.0 / xs)
    As = Tx_inv @ A @ Tx
    Bs = Tx_inv @ B @ Tu
    Qs = Tx @ np.asarray(Q, dtype=float) @ Tx
    Rs = Tu @ np.asarray(R, dtype=float) @ Tu
    Ks, Ps, used = _solve(As, Bs, Qs, Rs, discrete=discrete, method=method, where=where, name=name)
    Ps = 0.5 * (Ps + Ps.T)
    residual = riccati_residual(As, Bs, Qs, Rs, Ps, discrete=discrete)
    if not np.isfinite(residual) or residual > RICCATI_RTOL:
        raise SynthesisError(
            f"{where}: {name} Riccati residual {residual:.3g} exceeds {RICCATI_RTOL:g}: the "
            "weights are too ill-conditioned; widen the spread of [control.weights]"
        )
    K = Tu @ Ks @ Tx_inv
    P = Tx_inv @ Ps @ Tx_inv
    poles = np.linalg.eigvals(A - B @ K)
    stable = np.all(np.abs(poles) < 1.0) if discrete else np.all(poles.real < 0.0)
    if not stable:
        worst = poles[np.argmax(np.abs(poles) if discrete else poles.real)]
        bound = "|z| < 1" if discrete else "Re < 0"
        raise SynthesisError(
            f"{where}: {name} closed loop is not stable: pole {worst:.6g} violates {bound}; "
            "check the weights and the sample time"
        )
    return RiccatiSolution(K=K, P=P, poles=poles, residual=residual, method=used)


def _solve(A, B, Q, R, *, discrete: bool, method: str | None, where: str, name: str):
    """Riccati solve through python-control; retry with scipy if slycot complains."""
    import control

    fn = control.dlqr if discrete else control.lqr
    methods = [method] if method is not None else [None, "scipy"]
    last = None
    for m in methods:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                K, P, _ = fn(A, B, Q, R) if m is None else fn(A, B, Q, R, method=m)
            used = m or ("slycot" if _has_slycot() else "scipy")
            return np.asarray(K, dtype=float), np.asarray(P, dtype=float), used
        except Exception as e:  # warnings raised as errors, numpy/scipy errors, slycot's own types
            last = e
    msg = str(last).splitlines()[0] if str(last) else type(last).__name__
    raise SynthesisError(
        f"{where}: {name} Riccati solve failed ({msg}): check that Q and R are positive "
        "(semi)definite and every mode is controllable and weighted, or drop it with "
        "[control.weights] drop_states"
    ) from last


def _has_slycot() -> bool:
    try:
        import slycot  # noqa: F401
    except ImportError:
        return False
    return True
