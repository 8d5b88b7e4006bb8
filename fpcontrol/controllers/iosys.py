"""Controllers as python-control systems.

* :func:`lqr_statespace` (``LQRController.to_statespace()``): the sampled LQR/LQI law as a
  discrete ``control.StateSpace`` with named signals — inputs the measured state deviation
  (the plant's state names) and the reference (``<state>_ref``), outputs the plant's input
  names, states the integrators (``int_<state>``, state unit·s). Without saturation it is
  exactly :meth:`LQRController.step`, so ``ct.feedback``, ``ct.interconnect`` and
  python-control's margins apply to it.
* :func:`controller_nlsys`: any controller with ``reset()``/``step()`` (the linear MPC, the
  NMPC, a C library) as a discrete ``control.nlsys`` whose state is the controller's
  memory: the input it commands over the coming sample (one sample of computation delay,
  so the system is strictly proper and an interconnection has no algebraic loop) followed
  by its current plan (the MPC's scaled input sequence, the NMPC's shooting vector; zeros
  when it has none). The solver's own warm start (DAQP's active set) stays inside the
  wrapped controller, so one simulation must run from ``t = 0`` to the end in order; a
  new run from ``t = 0`` resets it.
"""

from __future__ import annotations

import numpy as np

from ..errors import SynthesisError

__all__ = ["lqr_statespace", "controller_nlsys"]


def lqr_statespace(ctrl, *, name: str | None = None):
    """The LQR/LQI law ``u = N_u r − K (x − r) − K_I z``, ``z⁺ = z + T (x_I − r_I)``.

    Parameters
    ----------
    ctrl : LQRController
        A controller with a sample time.
    name : str, optional
        System name (the controller's by default).

    Returns
    -------
    control.StateSpace
        Discrete with ``dt = ctrl.sample_time``; inputs ``[states..., <state>_ref...]``,
        outputs ``ctrl.inputs``, states ``int_<state>``. Saturation is not part of it.

    Raises
    ------
    SynthesisError
        The controller has no sample time.
    """
    import control as ct

    if ctrl.sample_time is None:
        raise SynthesisError(f"{ctrl.name}: to_statespace needs a sample time")
    T = float(ctrl.sample_time)
    states = list(ctrl.states)
    n, m, ni = len(states), ctrl.K.shape[0], len(ctrl.integrated)
    C_I = np.zeros((ni, n))
    for i, s in enumerate(ctrl.integrated):
        C_I[i, states.index(s)] = 1.0
    A = np.eye(ni)
    B = np.hstack([T * C_I, -T * C_I])
    C = -np.asarray(ctrl.K_i, dtype=float).reshape(m, ni)
    D = np.hstack([-ctrl.K, ctrl.feedforward + ctrl.K])
    return ct.ss(A, B, C, D, T, inputs=states + [f"{s}_ref" for s in states], outputs=list(ctrl.inputs),
                 states=[f"int_{s}" for s in ctrl.integrated], name=name or ctrl.name)


def _memory(ctrl) -> np.ndarray:
    """The controller's plan as a flat vector (empty shape from :func:`_memory_size`)."""
    last = getattr(ctrl, "last_solution", None)
    if isinstance(last, dict) and "nu" in last:
        return np.asarray(last["nu"], dtype=float)
    w = getattr(ctrl, "_w", None)
    return np.zeros(0) if w is None else np.asarray(w, dtype=float)


def _memory_size(ctrl) -> int:
    qp = getattr(getattr(ctrl, "problem", None), "qp", None)
    if qp is not None and hasattr(ctrl, "_backend"):
        be = ctrl._backend
        return int(getattr(be, "nv", None) or be.nz - getattr(be, "nx", 0))
    layout = getattr(ctrl, "_layout", None)
    return int(layout.nw) if layout is not None else 0


def controller_nlsys(ctrl, *, states=None, inputs=None, reference=None, name: str | None = None):
    """A stepping controller as a discrete ``control.nlsys`` (state = its memory).

    Parameters
    ----------
    ctrl : controller
        With ``sample_time``, ``reset()`` and ``step(x, reference) -> StepResult``
        (LinearMPC, NonlinearMPC, an LQR, a C library).
    states : sequence of str, optional
        Names of the measured state deviation, the system's inputs (default: the 12
        linear state names).
    inputs : sequence of str, optional
        Names of the commanded inputs, the system's outputs (default: the controller's
        ``inputs`` or ``input_names``).
    reference : (12,) array, optional
        The commanded deviation passed to every step (None: the equilibrium).
    name : str, optional
        System name.

    Returns
    -------
    control.NonlinearIOSystem
        ``dt = ctrl.sample_time``; state ``[u (m), plan]``; output ``u`` (the input
        computed at the previous sample, zero at the first).
    """
    import control as ct

    from ..plant.states import LINEAR_STATE_NAMES

    x_names = list(states) if states is not None else list(LINEAR_STATE_NAMES)
    u_names = list(inputs) if inputs is not None else list(
        getattr(ctrl, "inputs", None) or getattr(ctrl, "input_names", ()))
    m = len(u_names)
    nmem = _memory_size(ctrl)
    ref = None if reference is None else np.asarray(reference, dtype=float)
    cache = {"t": None, "next": None}

    def update(t, xs, x_meas, params):
        t = float(t)
        if cache["t"] is not None and t == cache["t"]:
            return cache["next"]  # the same sample asked again: no second step
        if cache["t"] is None or t < cache["t"] or t == 0.0:
            ctrl.reset()
        res = ctrl.step(np.asarray(x_meas, dtype=float), ref)
        mem = _memory(ctrl)
        out = np.zeros(m + nmem)
        out[:m] = res.u
        out[m:m + min(nmem, mem.size)] = mem[:nmem]
        cache["t"], cache["next"] = t, out
        return out

    def output(t, xs, x_meas, params):
        return np.asarray(xs, dtype=float)[:m]

    mem_names = [f"plan{i}" for i in range(nmem)]
    return ct.nlsys(update, output, states=[f"{u}_cmd" for u in u_names] + mem_names, inputs=x_names,
                    outputs=u_names, dt=float(ctrl.sample_time),
                    name=name or getattr(ctrl, "name", "controller"))
