"""Quadratic weights Q and R from design settings: explicit diagonals or Bryson's rule.

Bryson's rule sets ``Q_ii = 1 / x_i,max²`` and ``R_jj = 1 / u_j,max²``. On this plant the
allowed deviations span many orders of magnitude (0.1 mm against 0.5 rad/s, 1e-4 N·m
against 0.05 N), so Q and R entries span ten decades: synthesis code scales the problem
before calling a Riccati solver and checks the closed-loop eigenvalues afterwards.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..design.control import WeightSettings
from ..errors import DesignError

__all__ = ["Weights", "weight_matrices", "DEFAULT_BRYSON_STATE_MAX"]

#: Allowed deviations used when a design gives no weights at all, SI units.
DEFAULT_BRYSON_STATE_MAX = {
    "x": 1e-3, "y": 1e-3, "z": 1e-3,
    "vx": 1e-2, "vy": 1e-2, "vz": 1e-2,
    "theta_x": 2e-2, "theta_y": 2e-2, "theta_z": 2e-2,
    "omega_x": 2e-1, "omega_y": 2e-1, "omega_z": 2e-1,
}


@dataclass(frozen=True)
class Weights:
    """Diagonal weights on the kept states and the inputs (built by :func:`weight_matrices`).

    Parameters
    ----------
    Q : (n, n) array
        State weight, 1/(state unit)², on ``states``.
    R : (m, m) array
        Input weight, 1/(input unit)², on ``inputs``.
    states : tuple of str
        Names of the states kept (the plant's states minus ``dropped``).
    inputs : tuple of str
        Names of the inputs, the plant's order.
    dropped : tuple of str
        States removed on request (``drop_states``).
    state_scale, input_scale : (n,), (m,) arrays
        Characteristic magnitudes (the Bryson maxima, or 1/sqrt of the weights) for
        numerical scaling of the synthesis problems.
    source : str
        ``"bryson"``, ``"explicit"`` or ``"default"``.
    """

    Q: np.ndarray
    R: np.ndarray
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    dropped: tuple[str, ...]
    state_scale: np.ndarray
    input_scale: np.ndarray
    source: str

    def keep_mask(self, plant_states) -> np.ndarray:
        """Boolean mask over ``plant_states``, in the plant's order (True = kept).

        Parameters
        ----------
        plant_states : sequence of str
            The plant's state names.
        """
        return np.array([s not in self.dropped for s in plant_states])


def weight_matrices(
    states, inputs, input_limits, settings: WeightSettings | None, *, where: str = "[control.weights]"
) -> Weights:
    """Build Q and R.

    Parameters
    ----------
    states : sequence of str
        The plant's state names (``x, y, z, vx, ...``).
    inputs : sequence of str
        The plant's input names.
    input_limits : (m,) array
        Actuator limits in input units (``inf`` where none): default Bryson input maxima.
    settings : WeightSettings or None
        From ``[control.weights]``; None uses :data:`DEFAULT_BRYSON_STATE_MAX`.
    where : str
        Label for error messages.

    Raises
    ------
    DesignError
        A named state or input that the plant does not have; no finite input scale.
    """
    states = tuple(states)
    inputs = tuple(inputs)
    limits = np.asarray(input_limits, dtype=float)
    s = settings or WeightSettings()
    for name in list(s.state) + list(s.bryson_state_max) + list(s.drop_states):
        if name not in states:
            raise DesignError(f"{where}: state {name!r} is not a state of the plant ({', '.join(states)})")
    for name in list(s.input) + list(s.bryson_input_max):
        if name not in inputs:
            raise DesignError(f"{where}: input {name!r} is not an input of the plant ({', '.join(inputs)})")
    kept = tuple(n for n in states if n not in s.drop_states)
    if s.state:
        q = np.array([s.state.get(n, 0.0) for n in kept])
        with np.errstate(divide="ignore"):
            xscale = np.where(q > 0, 1.0 / np.sqrt(np.where(q > 0, q, 1.0)), np.nan)
        source = "explicit"
    else:
        maxima = s.bryson_state_max if s.bryson_state_max else DEFAULT_BRYSON_STATE_MAX
        source = "bryson" if s.bryson_state_max else "default"
        xmax = np.array([maxima.get(n, np.inf) for n in kept])
        q = np.where(np.isfinite(xmax), 1.0 / xmax**2, 0.0)
        xscale = np.where(np.isfinite(xmax), xmax, np.nan)
    # states without a weight get the scale of their family so that scaling stays sane
    for i, n in enumerate(kept):
        if not np.isfinite(xscale[i]):
            xscale[i] = DEFAULT_BRYSON_STATE_MAX.get(n, 1.0)
    r = np.empty(len(inputs))
    uscale = np.empty(len(inputs))
    for j, n in enumerate(inputs):
        if n in s.input:
            r[j] = s.input[n]
            uscale[j] = 1.0 / np.sqrt(r[j])
        else:
            umax = s.bryson_input_max.get(n, limits[j] if j < limits.size else np.inf)
            if not np.isfinite(umax) or umax <= 0:
                raise DesignError(
                    f"{where}: input {n!r} has no limit and no weight: give input.{n} or bryson_input_max"
                )
            r[j] = 1.0 / umax**2
            uscale[j] = umax
    return Weights(Q=np.diag(q), R=np.diag(r), states=kept, inputs=inputs, dropped=tuple(s.drop_states),
                   state_scale=xscale, input_scale=uscale, source=source)
