"""Approach guidance on thrusters: a linear MPC (DAQP) outside the potential well.

Before cooling no image acts, so the chaser's motion relative to the superconductors is a
double integrator in translation and rotation, plus the Clohessy–Wiltshire terms of a
circular orbit when the design has one (the Hill matrices of
:func:`fpcontrol.plant.twobody.hill_matrices`, rotated into the target frame):

    δρ̈ = R_tᵀ C_r R_t δρ + R_tᵀ C_v R_t δρ̇ + R_c F_b / m_c,    δθ̈ = I⁻¹ τ_b

about the cooling pose (deviation states ``[δρ, δρ̇, δθ, δω]`` as everywhere). The MPC
(:class:`~fpcontrol.controllers.mpc.MPCProblem` + DAQP, the condensed inputs-only QP) has
the thrust and torque limits, an **approach cone** (:func:`~fpcontrol.controllers.mpc.
corridor_constraints`: apex behind the cooling pose, axis the docking axis) and a
**glide slope** that is the terminal speed limit at the cooling pose: the closing speed
along the axis must stay below ``v_T + k·d`` at distance ``d`` from the cooling pose, so it
reaches the pose at no more than ``v_T``. Both are soft rows (exact penalty).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from ..errors import MPCError
from .base import StepResult
from .mpc import LinearMPC, MPCProblem, StateConstraints, corridor_constraints

__all__ = ["ApproachGuidance", "approach_plant"]


def approach_plant(mass: float, inertia, force_axes, torque_axes, *, mean_motion: float = 0.0,
                   target_rotation=None, chaser_rotation=None):
    """Continuous ``(A, B)`` of the free relative motion about the cooling pose.

    Parameters
    ----------
    mass : float, kg
        Chaser mass.
    inertia : (3, 3) array, kg·m²
        Chaser inertia (body axes).
    force_axes : (3, m) array
        Body-frame force per unit of each input (N per input unit; zero columns for
        inputs that are not forces).
    torque_axes : (3, m) array
        Body-frame torque per unit of each input.
    mean_motion : float, rad/s
        Orbit mean motion (0: free space).
    target_rotation : (3, 3) array, optional
        Target attitude in the LVLH frame (identity by default).
    chaser_rotation : (3, 3) array, optional
        Chaser attitude relative to the target at the cooling pose (identity by default).

    Returns
    -------
    A : (12, 12) array
    B : (12, m) array
    """
    from ..plant.twobody import hill_matrices

    Rt = np.eye(3) if target_rotation is None else np.asarray(target_rotation, dtype=float)
    Rc = np.eye(3) if chaser_rotation is None else np.asarray(chaser_rotation, dtype=float)
    Cr, Cv = hill_matrices(mean_motion)
    A = np.zeros((12, 12))
    A[0:3, 3:6] = np.eye(3)
    A[3:6, 0:3] = Rt.T @ Cr @ Rt
    A[3:6, 3:6] = Rt.T @ Cv @ Rt
    A[6:9, 9:12] = np.eye(3)
    Fa, Ta = np.asarray(force_axes, dtype=float), np.asarray(torque_axes, dtype=float)
    B = np.zeros((12, Fa.shape[1]))
    B[3:6] = Rc @ Fa / float(mass)
    B[9:12] = np.linalg.solve(np.asarray(inertia, dtype=float), Ta)
    return A, B


def _zoh(A, B, T):
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * T)
    return E[:n, :n], E[:n, n:]


class ApproachGuidance:
    """The approach MPC: DAQP on the condensed QP, cone and glide slope as soft rows.

    Parameters
    ----------
    A, B : arrays
        Continuous plant (:func:`approach_plant`), deviation from the cooling pose.
    input_limits : (m,) array
        Symmetric limits of the guidance inputs (N, N·m).
    sample_time : float, s
        Guidance sample time.
    horizon : int
        Prediction horizon, samples.
    state_max : (4,) array
        Bryson maxima: position (m), speed (m/s), attitude (rad), rate (rad/s).
    axis : (3,) array
        Docking axis in the superconductors' frame, pointing from the cooling pose out
        toward the approaching chaser.
    cone_half_angle : float, rad
        Approach cone half-angle.
    apex_behind : float, m
        The cone's apex sits this far behind the cooling pose along ``-axis``.
    terminal_speed : float, m/s
        Closing speed allowed at the cooling pose.
    glide_slope : float, 1/s
        Allowed closing speed grows by this per metre of distance from the cooling pose.
    inputs : sequence of str, optional
        Input names.

    Raises
    ------
    MPCError
        Malformed data (shapes, limits, weights).
    """

    accepts_full_state = False

    def __init__(self, A, B, input_limits, *, sample_time: float, horizon: int, state_max,
                 axis, cone_half_angle: float, apex_behind: float, terminal_speed: float,
                 glide_slope: float, inputs=None):
        A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
        if A.shape != (12, 12) or B.shape[0] != 12:
            raise MPCError(f"approach plant must be 12 states, got A {A.shape}, B {B.shape}")
        if not (terminal_speed > 0 and glide_slope > 0):
            raise MPCError("approach terminal_speed and glide_slope must be > 0")
        e = np.asarray(axis, dtype=float)
        e = e / np.linalg.norm(e)
        self.axis = e
        self.sample_time = float(sample_time)
        Ad, Bd = _zoh(A, B, self.sample_time)
        smax = np.asarray(state_max, dtype=float)
        scale = np.repeat(smax, 3)
        Q = np.diag(1.0 / scale**2)
        lim = np.asarray(input_limits, dtype=float)
        R = np.diag(1.0 / lim**2)

        class _Pose:  # the cone is written about the cooling pose (deviation origin)
            position = np.zeros(3)

        cone = corridor_constraints(_Pose, cone_half_angle, e, -apex_behind * e, scale=1e-3)
        # glide slope: closing speed -e·δv <= v_T + k e·δr  <=>  -k e·δr - e·δv <= v_T
        g = np.zeros((1, 12))
        g[0, 0:3] = -glide_slope * e
        g[0, 3:6] = -e
        glide = StateConstraints(g, np.array([-np.inf]), np.array([terminal_speed]),
                                 np.array([1e-4]), ("closing speed (glide slope)",))
        rows = StateConstraints.stack([cone, glide], 12)
        self.problem = MPCProblem(Ad, Bd, Q, R, lim, horizon=int(horizon),
                                  sample_time=self.sample_time, constraints=rows,
                                  inputs=inputs)
        self.mpc = LinearMPC(self.problem, solver="daqp", name="approach")
        self.name = "approach"
        self.input_limits = lim

    def reset(self) -> None:
        """Forget the warm start."""
        self.mpc.reset()

    def step(self, x_dev, reference=None) -> StepResult:
        """One guidance step from the deviation from the cooling pose.

        Parameters
        ----------
        x_dev : (12,) array
            ``[δρ (m), δρ̇ (m/s), δθ (rad), δω (rad/s)]`` from the cooling pose.
        reference : array, optional
            Ignored: the guidance flies to the cooling pose.

        Returns
        -------
        StepResult
            The MPC's (guidance inputs only).
        """
        return self.mpc.step(x_dev)
