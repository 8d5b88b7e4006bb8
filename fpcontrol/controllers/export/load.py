"""Read an export directory back into working controllers: ``load_controllers(DIR)``.

LQR/LQI come back from their gains and feedforward; the linear MPC from its problem
(prediction model, weights, limits, soft rows, scales, fallback gain) and solver settings,
its terminal cost and condensed QP rebuilt by the same code from the same numbers; the
NMPC from the design (``design.toml`` in the directory, checked against the stored
sha256, or a design given by the caller) and the stored settings, weights, terminal weight
and LQR gain. Each loaded controller's ``step`` equals the exported one's (the tests fly
both in one closed loop and compare every input to 1e-12).

A directory whose ``format_version`` is not :data:`FORMAT_VERSION`, whose design file does
not match its sha256, or that is loaded against another design is refused in one line.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import ExportError
from .directory import FORMAT_VERSION, MANIFEST, design_sha256

__all__ = ["load_controllers", "LoadedControllers"]


@dataclass
class LoadedControllers:
    """What :func:`load_controllers` read.

    Parameters
    ----------
    path : Path
        The export directory.
    format_version : int
    design_name : str
    design_sha256 : str or None
        sha256 of the design file the controllers were made from (None: built in code).
    controllers : dict of str to controller
        Ready to ``reset()`` and ``step()``.
    reference : (12,) array
        The commanded deviation of ``[control.reference]``.
    design : Design or None
        The design read from ``design.toml`` (or the one given).
    manifest : dict
        ``controllers.json`` as read.
    """

    path: Path
    format_version: int
    design_name: str
    design_sha256: str | None
    controllers: dict = field(default_factory=dict)
    reference: np.ndarray = field(default_factory=lambda: np.zeros(12))
    design: object = None
    manifest: dict = field(default_factory=dict, repr=False)

    def __getitem__(self, name: str):
        try:
            return self.controllers[name]
        except KeyError:
            have = ", ".join(self.controllers)
            raise KeyError(f"{self.path}: no controller {name!r}; it has {have}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.controllers

    def __iter__(self):
        return iter(self.controllers)


def _inf(v):
    return np.inf if v == "inf" else (-np.inf if v == "-inf" else (np.nan if v == "nan" else v))


def _arr(a) -> np.ndarray:
    return np.array([_inf(v) for v in a], dtype=float) if isinstance(a, list) else np.asarray(a, float)


def load_controllers(path, *, design=None, names=None) -> LoadedControllers:
    """Rebuild every controller of an export directory.

    Parameters
    ----------
    path : str or Path
        A directory written by :func:`~fpcontrol.controllers.export.directory.export_controllers`
        (``fpcontrol design --out`` or ``fpcontrol export --out``).
    design : Design, optional, keyword-only
        The design to check the export against (its file's sha256 must match) and to
        rebuild the NMPC from; by default the directory's ``design.toml``.
    names : sequence of str, optional, keyword-only
        Load only these controllers.

    Returns
    -------
    LoadedControllers

    Raises
    ------
    ExportError
        Not an export directory, an unsupported ``format_version``, a design whose sha256
        does not match, a controller that is not in the directory, or damaged files.
    """
    root = Path(path)
    man_path = root / MANIFEST
    if not man_path.is_file():
        raise ExportError(f"{root}: not an fpcontrol export (no {MANIFEST})")
    try:
        doc = json.loads(man_path.read_text())
    except (OSError, ValueError) as e:
        raise ExportError(f"{man_path}: cannot be read as JSON ({e})") from None
    version = doc.get("format_version")
    if version != FORMAT_VERSION:
        raise ExportError(f"{man_path}: format_version = {version!r}, this fpcontrol reads "
                          f"format_version {FORMAT_VERSION}; export the design again")
    stored_hash = doc.get("design_sha256")
    loaded_design = None
    dfile = doc.get("design_file")
    if dfile:
        from ...design import loads_design

        text = (root / dfile).read_text() if (root / dfile).is_file() else None
        if text is None:
            raise ExportError(f"{root}: {dfile} is missing (its sha256 is {stored_hash})")
        if design_sha256(text) != stored_hash:
            raise ExportError(f"{root / dfile}: sha256 {design_sha256(text)} does not match "
                              f"design_sha256 = {stored_hash} in {MANIFEST}: the file was changed")
        loaded_design = loads_design(text, where=str(root / dfile))
    if design is not None:
        given = design_sha256(design)
        if given is None or given != stored_hash:
            where = getattr(design, "source", None) or getattr(design, "name", "design")
            raise ExportError(
                f"{root}: exported from design {doc.get('design')!r} (sha256 {stored_hash}), not from "
                f"{where} (sha256 {given}); export this design again or load without design=")
        loaded_design = design
    try:
        npz = dict(np.load(root / "controllers.npz", allow_pickle=False))
    except (OSError, ValueError) as e:
        raise ExportError(f"{root / 'controllers.npz'}: cannot be read ({e})") from None
    entries = doc.get("controllers", {})
    wanted = list(entries) if names is None else list(names)
    out = LoadedControllers(path=root, format_version=version, design_name=doc.get("design"),
                            design_sha256=stored_hash, design=loaded_design, manifest=doc,
                            reference=np.asarray(npz.get("reference_state", doc.get("reference_state",
                                                                                     np.zeros(12))), float))
    for name in wanted:
        if name not in entries:
            raise ExportError(f"{root}: no controller {name!r} (it has {', '.join(entries)})")
        entry = entries[name]
        arrays = {k.split("/", 1)[1]: v for k, v in npz.items() if k.startswith(f"{name}/")}
        kind = entry.get("type")
        try:
            if kind == "LQRController":
                out.controllers[name] = _lqr(entry, arrays)
            elif kind == "LinearMPC":
                out.controllers[name] = _mpc(entry, arrays)
            elif kind == "NonlinearMPC":
                out.controllers[name] = _nmpc(entry, arrays, loaded_design, root)
            else:
                raise ExportError(f"{root}: controller {name!r} has type {kind!r}, which this fpcontrol "
                                  "cannot load")
        except KeyError as e:
            raise ExportError(f"{root}: controller {name!r} lacks {e} in controllers.npz/.json") from None
    return out


def _lqr(entry, a):
    from ..lqr import LQRController

    poles = np.asarray(a["poles"])
    return LQRController(
        name=entry["name"], discrete=bool(entry["discrete"]), sample_time=entry["sample_time_s"],
        states=tuple(entry["states"]), inputs=tuple(entry["inputs"]),
        dropped=tuple(entry["dropped_states"]), integrated=tuple(entry["integrated_states"]),
        K=np.asarray(a["K"], float), K_i=np.asarray(a["K_i"], float).reshape(len(entry["inputs"]), -1),
        P=np.asarray(a["P"], float), Q=np.asarray(a["Q"], float), R=np.asarray(a["R"], float),
        poles=poles, riccati_residual=float(entry["riccati_residual_rel"]),
        method=entry["riccati_method"], feedforward=np.asarray(a["feedforward"], float),
        input_limits=np.array([np.inf if v is None else float(v) for v in entry["input_limits"]]),
        saturate=bool(entry["saturate"]),
    )


def _mpc(entry, a):
    from ..mpc import LinearMPC, MPCProblem, StateConstraints

    rb = entry["rebuild"]
    cons = StateConstraints(a["G"], a["lower"], a["upper"], a["scale"], tuple(rb["state_constraint_names"]))
    problem = MPCProblem(
        a["A"], a["B"], a["Q"], a["R"], a["input_limits"], horizon=int(entry["horizon"]),
        sample_time=float(entry["sample_time_s"]), constraints=cons,
        hard_state_constraints=bool(entry["hard_state_constraints"]),
        slack_weight=float(entry["slack_weight"]),
        slack_quadratic_weight=float(entry["slack_quadratic_weight"]),
        state_scale=a["state_scale"], input_scale=a["input_scale"], fallback_gain=a["K"],
        states=tuple(entry["states"]), inputs=tuple(entry["inputs"]), full_states=tuple(rb["full_states"]),
    )
    return LinearMPC(problem, rb["solver"], max_iterations=int(rb["max_iterations"]),
                     osqp_form=rb.get("osqp_form", "sparse"), name=entry["name"])


def _nmpc(entry, a, design, root):
    from ...design.control import MPCSettings
    from ...plant.equilibrium import find_equilibrium
    from ..nmpc import NMPCProblem, NonlinearMPC
    from ..weights import Weights

    rb = entry["rebuild"]
    if design is None:
        raise ExportError(f"{root}: the NMPC is rebuilt from its design, and this export holds no "
                          "design.toml (a design built in code): pass design= to load_controllers")
    interface = design.interface
    eq = find_equilibrium(interface)
    stored = np.asarray(rb["equilibrium_state"], float)
    if stored.shape != np.shape(eq.state) or not np.allclose(eq.state, stored, rtol=0, atol=1e-12):
        # the design hash matched, so only another fpcontrol's equilibrium search can differ
        raise ExportError(f"{root}: the NMPC's equilibrium {stored.tolist()} is not the design's "
                          f"{np.asarray(eq.state).tolist()} (another fpcontrol version?); export again")
    w = rb["weights"]
    weights = Weights(Q=a["Q"], R=a["R"], states=tuple(w["states"]), inputs=tuple(w["inputs"]),
                      dropped=tuple(w["dropped"]), state_scale=a["state_scale"],
                      input_scale=a["input_scale"], source=w["source"])
    mpc_settings = design.control.mpc if design.control.mpc is not None else MPCSettings()
    problem = NMPCProblem(interface=interface, equilibrium=eq, sample_time=float(rb["sample_time_s"]),
                          weights=weights, terminal_weight=a["terminal_weight"], lqr_gain=a["lqr_gain"],
                          horizon=int(rb["horizon"]), integrator_steps=int(rb["integrator_steps"]),
                          constraints=mpc_settings)
    return NonlinearMPC(problem, rb["solver"], max_iterations=int(rb["max_iterations"]),
                        qp_solver=rb["qp_solver"], jit=bool(rb["jit"]), name=entry.get("name") or "nmpc")
