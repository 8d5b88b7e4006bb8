"""CasADi functions of the image model, built from the same definition as the numpy model.

These are named :class:`casadi.Function` objects on ``SX`` symbols: automatic
differentiation (:mod:`fpcontrol.plant.linearization`) and nonlinear MPC use them. No physics is
written here: it calls :meth:`Interface.rhs`, :meth:`Interface.terms` and
:meth:`Interface.mechanical_energy` with the CasADi back end.
"""

from __future__ import annotations

from .backends import CASADI
from .interface import Interface

__all__ = ["dynamics_function", "wrench_function", "energy_function"]


def _split(sym, n):
    return tuple(sym[i] for i in range(n))


def _n_states(model) -> int:
    return int(getattr(model, "n_states", 13))


def dynamics_function(interface: Interface):
    """``casadi.Function('fpcontrol_dynamics', [x (n), u (n_inputs)], [xdot (n)])``.

    Parameters
    ----------
    interface : Interface or TwoBody
        The image model (``rhs`` on ``SX`` symbols): 13 states for one body, 26 for a
        chaser and a free target (:class:`~fpcontrol.plant.twobody.TwoBody`).
    """
    import casadi as ca

    n = _n_states(interface)
    x = ca.SX.sym("x", n)
    u = ca.SX.sym("u", interface.n_inputs)
    rhs = interface.rhs(_split(x, n), _split(u, interface.n_inputs), CASADI)
    return ca.Function("fpcontrol_dynamics", [x, u], [ca.vertcat(*rhs)], ["x", "u"], ["xdot"])


def wrench_function(interface: Interface):
    """``casadi.Function('fpcontrol_wrench', [r (3), q (4), u], [force (3), torque (3)])``.

    Inertial force (N) and torque about the centre of mass (N·m).

    Parameters
    ----------
    interface : Interface
        The image model (:meth:`Interface.terms` on ``SX`` symbols).
    """
    import casadi as ca

    r = ca.SX.sym("r", 3)
    q = ca.SX.sym("q", 4)
    u = ca.SX.sym("u", interface.n_inputs)
    F, tau, _ = interface.terms(_split(r, 3), _split(q, 4), _split(u, interface.n_inputs), CASADI)
    return ca.Function(
        "fpcontrol_wrench", [r, q, u], [ca.vertcat(*F), ca.vertcat(*tau)],
        ["r", "q", "u"], ["force", "torque"],
    )


def energy_function(interface: Interface):
    """``casadi.Function('fpcontrol_energy', [x (n), u], [E])``: total mechanical energy, J.

    Parameters
    ----------
    interface : Interface or TwoBody
        The image model (``mechanical_energy`` on ``SX`` symbols).
    """
    import casadi as ca

    n = _n_states(interface)
    x = ca.SX.sym("x", n)
    u = ca.SX.sym("u", interface.n_inputs)
    E = interface.mechanical_energy(_split(x, n), _split(u, interface.n_inputs), CASADI)
    return ca.Function("fpcontrol_energy", [x, u], [E], ["x", "u"], ["energy"])
