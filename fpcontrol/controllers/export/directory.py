"""Write a :class:`ControllerSet` and its plant to a directory that loads back.

Layout of ``DIR`` (format :data:`FORMAT_VERSION`, documented in ``docs/export.md``)::

    controllers.json   format_version, design name and sha256, names, units, gains, poles,
                       Riccati residuals, and per controller what rebuilds it (type, solver,
                       settings)
    controllers.npz    matrices, keys "<controller>/<matrix>" (e.g. "dlqr/K", "mpc/P")
    controllers.mat    the same matrices for MATLAB/Simulink (scipy.io.savemat): one struct
                       per controller ("dlqr.K", "mpc.A"), plus "weights" and "plant"
    plant.json         A, B, C, D, Ad, Bd, names, units, equilibrium (``LinearPlant.to_dict``)
    plant.npz          A, B, C, D, Ad, Bd, states, inputs, outputs, equilibrium position/quaternion
    design.toml        the design file's text (its sha256 is in controllers.json), when the
                       design came from a file: the NMPC is rebuilt from it

The directory is written atomically: everything goes into a temporary sibling directory
that is then renamed onto ``DIR`` (a previous export there is replaced; a directory with
other files is refused). :func:`~fpcontrol.controllers.export.load.load_controllers` reads
it back.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from ... import __version__
from ..._files import staged_directory
from ..._json import json_number, jsonable
from ...errors import ExportError

__all__ = ["export_controllers", "ExportError", "MANIFEST", "FORMAT_VERSION", "controller_summary",
           "design_sha256", "design_text"]

#: File that marks a directory as an fpcontrol export (so it may be replaced).
MANIFEST = "controllers.json"
#: Version of the export layout; :func:`load_controllers` refuses any other.
FORMAT_VERSION = 1
_FILES = ("controllers.json", "controllers.npz", "controllers.mat", "plant.json", "plant.npz")


def design_text(design) -> str | None:
    """The text of the design's file, or None for a design built in code.

    Parameters
    ----------
    design : Design
    """
    src = getattr(design, "source", None)
    if src is None or not Path(src).is_file():
        return None
    return Path(src).read_text()


def design_sha256(design) -> str | None:
    """sha256 of the design file's text (UTF-8), or None for a design built in code.

    Parameters
    ----------
    design : Design or str
        A design, or the text of a design file.
    """
    text = design if isinstance(design, str) else design_text(design)
    return None if text is None else hashlib.sha256(text.encode()).hexdigest()


def controller_summary(ctrl) -> dict:
    """JSON-ready description of one controller (its ``to_dict()`` or its settings).

    Parameters
    ----------
    ctrl : controller
        LQR/LQI, MPC or NMPC, or any object with ``name`` and ``sample_time``.
    """
    if hasattr(ctrl, "to_dict"):
        out = jsonable(ctrl.to_dict())
    else:
        out = {"type": type(ctrl).__name__, "name": getattr(ctrl, "name", None),
               "sample_time_s": getattr(ctrl, "sample_time", None)}
        for attr in ("settings", "horizon"):
            if hasattr(ctrl, attr):
                out[attr] = jsonable(getattr(ctrl, attr))
    out["type"] = type(ctrl).__name__
    out.update(_rebuild_info(ctrl))
    return out


def _rebuild_info(ctrl) -> dict:
    """What the loader needs beyond the matrices: solver and its settings."""
    from ..mpc import LinearMPC
    from ..nmpc import NonlinearMPC

    if isinstance(ctrl, LinearMPC):
        be = ctrl._backend
        return {"rebuild": {"solver": ctrl.solver, "max_iterations": ctrl.max_iterations,
                            "osqp_form": getattr(be, "form", "sparse"),
                            "state_constraint_names": list(ctrl.constraints.names),
                            "full_states": list(ctrl.problem.full_states)}}
    if isinstance(ctrl, NonlinearMPC):
        w = ctrl.weights
        return {"rebuild": {"solver": ctrl.solver, "qp_solver": ctrl.qp_solver,
                            "max_iterations": ctrl.max_iterations, "jit": ctrl.jit,
                            "horizon": ctrl.horizon, "integrator_steps": ctrl.problem.integrator_steps,
                            "sample_time_s": ctrl.sample_time,
                            "weights": {"states": list(w.states), "inputs": list(w.inputs),
                                        "dropped": list(w.dropped), "source": w.source},
                            "equilibrium_state": np.asarray(ctrl.equilibrium.state).tolist(),
                            "equilibrium_inputs": np.asarray(ctrl.equilibrium.inputs).tolist()}}
    return {}


def _controller_arrays(ctrl) -> dict[str, np.ndarray]:
    from ..nmpc import NonlinearMPC

    if isinstance(ctrl, NonlinearMPC):
        arrays = {"Q": ctrl.weights.Q, "R": ctrl.weights.R, "state_scale": ctrl.weights.state_scale,
                  "input_scale": ctrl.weights.input_scale, "terminal_weight": ctrl.terminal_weight,
                  "lqr_gain": ctrl.lqr_gain}
    else:
        arrays = ctrl.arrays() if hasattr(ctrl, "arrays") else {}
        if hasattr(ctrl, "problem") and hasattr(ctrl.problem, "state_scale"):
            arrays = {**arrays, "state_scale": ctrl.problem.state_scale,
                      "input_scale": ctrl.problem.input_scale}
    out = {}
    for k, v in arrays.items():
        a = np.asarray(v.toarray() if hasattr(v, "toarray") else v)
        if a.dtype == object:
            continue
        out[k] = a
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


def _mat_struct(arrays: dict) -> dict:
    """numpy arrays for ``savemat``: complex poles stay complex, strings become cell arrays."""
    out = {}
    for k, v in arrays.items():
        a = np.asarray(v)
        out[k] = a.astype(object) if a.dtype.kind == "U" else a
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
    from scipy.io import savemat

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ExportError(f"--out {out}: is a file, not a directory")
    if out.is_dir() and any(out.iterdir()) and not (out / MANIFEST).is_file():
        raise ExportError(f"--out {out}: directory exists and is not an fpcontrol export "
                          f"(no {MANIFEST}); choose an empty or new directory")
    design = cset.design
    w = cset.weights
    text = design_text(design)
    files = list(_FILES) + (["design.toml"] if text is not None else [])
    doc = {
        "format_version": FORMAT_VERSION,
        "fpcontrol_version": __version__,
        "design": getattr(design, "name", None),
        "design_sha256": design_sha256(text) if text is not None else None,
        "design_file": "design.toml" if text is not None else None,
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
        "files": files,
    }
    arrays: dict[str, np.ndarray] = {"weights/Q": w.Q, "weights/R": w.R,
                                     "weights/state_scale": np.asarray(w.state_scale),
                                     "weights/input_scale": np.asarray(w.input_scale),
                                     "reference_state": cset.reference}
    mat: dict[str, dict] = {"weights": {"Q": w.Q, "R": w.R}, "plant": _mat_struct(_plant_arrays(cset.plant))}
    for name, c in cset.controllers.items():
        ca = _controller_arrays(c)
        arrays.update({f"{name}/{k}": v for k, v in ca.items()})
        mat[name] = _mat_struct(ca)
    with staged_directory(out, files, ExportError) as tmp:
        (tmp / "controllers.json").write_text(json.dumps(jsonable(doc), indent=1) + "\n")
        np.savez(tmp / "controllers.npz", **arrays)
        savemat(tmp / "controllers.mat", mat, oned_as="column", long_field_names=True)
        (tmp / "plant.json").write_text(json.dumps(jsonable(cset.plant.to_dict()), indent=1) + "\n")
        np.savez(tmp / "plant.npz", **_plant_arrays(cset.plant))
        if text is not None:
            (tmp / "design.toml").write_text(text)
    return out
