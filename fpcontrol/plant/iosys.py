"""The image model as a python-control system: :func:`interface_nlsys`.

``Interface.to_nlsys()`` returns a continuous ``control.NonlinearIOSystem`` whose update
function is :meth:`Interface.dynamics` (the one image model), with the 13 named states
``x, y, z, vx, vy, vz, qx, qy, qz, qw, omega_x, omega_y, omega_z`` (SI, quaternion scalar
last), the interface's named inputs (absolute actuator inputs, N, N·m, A) and the state
as output. ``ct.input_output_response`` then integrates the same model as
:func:`fpcontrol.plant.simulation.simulate`.
"""

from __future__ import annotations

import numpy as np

from .states import STATE_NAMES

__all__ = ["interface_nlsys"]


def interface_nlsys(interface, *, name: str | None = None):
    """``control.nlsys`` of the image model.

    Parameters
    ----------
    interface : Interface
        The model.
    name : str, optional
        System name (default ``"fpcontrol_interface"``).

    Returns
    -------
    control.NonlinearIOSystem
        States and outputs :data:`~fpcontrol.plant.states.STATE_NAMES`, inputs
        ``interface.input_names``.
    """
    import control as ct

    names = list(interface.input_names)
    m = len(names)

    def update(t, x, u, params):
        return interface.dynamics(np.asarray(x, dtype=float), np.asarray(u, dtype=float).reshape(m)
                                  if m else None)

    def output(t, x, u, params):
        return np.asarray(x, dtype=float)

    return ct.nlsys(update, output, states=list(STATE_NAMES), inputs=names or 0,
                    outputs=list(STATE_NAMES), name=name or "fpcontrol_interface", dt=0)
