"""Write a :class:`ControllerSet` and its plant to a directory: JSON for people, npz for code.

Layout of ``DIR``::

    controllers.json   names, units, gains, closed-loop poles (with frequency and damping),
                       Riccati residuals, settings, notes
    controllers.npz    matrices, keys "<controller>/<matrix>" (e.g. "dlqr/K", "mpc/P")
    plant.json         A, B, C, D, Ad, Bd, names, units, equilibrium (``LinearPlant.to_dict``)
    plant.npz          A, B, C, D, Ad, Bd, states, inputs, outputs, equilibrium position/quaternion

The directory is written atomically: everything goes into a temporary sibling directory
that is then renamed onto ``DIR`` (a previous export there is replaced; a directory with
other files is refused). A controller contributes ``to_dict()`` (JSON) and ``arrays()``
(npz) when it has them — the MPC and NMPC objects follow the same convention.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .._files import staged_directory
from .._json import json_number, jsonable
from ..errors import ExportError

__all__ = ["export_controllers", "ExportError", "MANIFEST", "controller_summary"]

#: File that marks a directory as an fpcontrol export (so it may be replaced).
MANIFEST = "controllers.json"
_FILES = ("controllers.json", "controllers.npz", "plant.json", "plant.npz")


def controller_summary(ctrl) -> dict:
    """JSON-ready description of one controller (its ``to_dict()`` or its settings).

    Parameters
    ----------
    ctrl : controller
        LQR/LQI, MPC or NMPC, or any object with ``name`` and ``sample_time``.
    """
    if hasattr(ctrl, "to_dict"):
        return jsonable(ctrl.to_dict())
    out = {"type": type(ctrl).__name__, "name": getattr(ctrl, "name", None),
           "sample_time_s": getattr(ctrl, "sample_time", None)}
    for attr in ("settings", "horizon"):
        if hasattr(ctrl, attr):
            out[attr] = jsonable(getattr(ctrl, attr))
    return out


def _controller_arrays(name: str, ctrl) -> dict[str, np.ndarray]:
    arrays = ctrl.arrays() if hasattr(ctrl, "arrays") else {}
    out = {}
    for k, v in arrays.items():
        a = np.asarray(v.toarray() if hasattr(v, "toarray") else v)
        if a.dtype == object:
            continue
        out[f"{name}/{k}"] = a
    return out


def _plant_arrays(plant) -> dict[str, np.ndarray]:
    out = {
        "A": plant.A, "B": plant.B, "C": plant.C, "D": plant.D,
        "states": np.array(plant.states), "inputs": np.array(plant.inputs),
        "outputs": np.array(plant.outputs), "state_units": np.array(plant.state_units),
        "equilibrium_position_m": np.asarray(plant.equilibrium.position),
        "equilibrium_quaternion_xyzw": np.asarray(plant.equilibrium.quaternion),
    }
    if plant.discrete is not None:
        out["Ad"] = np.asarray(plant.discrete.A)
        out["Bd"] = np.asarray(plant.discrete.B)
        out["sample_time_s"] = np.array(float(plant.discrete.dt))
    return out


def export_controllers(cset, out_dir) -> Path:
    """Write the controllers and their plant to ``out_dir`` atomically.

    Parameters
    ----------
    cset : ControllerSet
        From :func:`~fpcontrol.controllers.synthesis.synthesize`.
    out_dir : str or Path
        Target directory; created, or replaced when it holds a previous export.

    Returns
    -------
    Path
        The directory written.

    Raises
    ------
    ExportError
        ``out_dir`` is a file, or a non-empty directory that is not an fpcontrol export,
        or cannot be written.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ExportError(f"--out {out}: is a file, not a directory")
    if out.is_dir() and any(out.iterdir()) and not (out / MANIFEST).is_file():
        raise ExportError(f"--out {out}: directory exists and is not an fpcontrol export "
                          f"(no {MANIFEST}); choose an empty or new directory")
    design = cset.design
    w = cset.weights
    doc = {
        "design": getattr(design, "name", None),
        "source": None if getattr(design, "source", None) is None else str(design.source),
        "sample_time_s": cset.plant.sample_time,
        "states": list(cset.plant.states),
        "state_units": list(cset.plant.state_units),
        "inputs": list(cset.plant.inputs),
        "input_limits": [json_number(v) for v in design.model.input_limits],
        "reference_state": cset.reference.tolist(),
        "weights": {
            "source": w.source, "states": list(w.states), "inputs": list(w.inputs),
            "dropped_states": list(w.dropped),
            "Q_diag": np.diag(w.Q).tolist(), "R_diag": np.diag(w.R).tolist(),
            "state_scale": np.asarray(w.state_scale).tolist(),
            "input_scale": np.asarray(w.input_scale).tolist(),
        },
        "control_settings": jsonable(design.control),
        "controllers": {name: controller_summary(c) for name, c in cset.controllers.items()},
        "notes": list(cset.notes),
        "files": list(_FILES),
    }
    arrays: dict[str, np.ndarray] = {"weights/Q": w.Q, "weights/R": w.R}
    for name, c in cset.controllers.items():
        arrays.update(_controller_arrays(name, c))
    with staged_directory(out, _FILES, ExportError) as tmp:
        (tmp / "controllers.json").write_text(json.dumps(jsonable(doc), indent=1) + "\n")
        np.savez(tmp / "controllers.npz", **arrays)
        (tmp / "plant.json").write_text(json.dumps(jsonable(cset.plant.to_dict()), indent=1) + "\n")
        np.savez(tmp / "plant.npz", **_plant_arrays(cset.plant))
    return out
