"""fpcontrol: control design for docking across flux-pinned interfaces.

The pipeline, one subpackage per stage, imports pointing down only::

    design file -> design (Design) -> plant (image model, equilibrium, linear plant)
                -> controllers (LQR/LQI, MPC, NMPC) -> verify (nonlinear closed loop,
                   margins, Monte Carlo, CI gate) -> report (HTML + PDF)

The names below are the public API. They load on first use, so ``import fpcontrol`` costs
only numpy: CasADi, python-control, scipy, matplotlib and WeasyPrint are imported by the
stage that needs them.
"""

import importlib as _importlib

__version__ = "0.1.0"

#: Public name -> module that defines it.
_WHERE = {
    # design
    "Design": "design", "load_design": "design", "loads_design": "design",
    # plant
    "Actuator": "plant", "Interface": "plant", "Magnet": "plant", "RigidBody": "plant",
    "Superconductor": "plant", "Equilibrium": "plant", "find_equilibrium": "plant",
    "LinearPlant": "plant", "linearize": "plant", "ModalAnalysis": "plant",
    "modal_analysis": "plant", "Envelope": "plant", "validity_envelope": "plant",
    "Trajectory": "plant", "simulate": "plant", "Coil": "plant", "TwoBody": "plant",
    "TwoBodyEquilibrium": "plant", "find_two_body_equilibrium": "plant",
    # controllers
    "ControllerSet": "controllers", "synthesize": "controllers", "load_controllers": "controllers",
    "export_c": "controllers", "load_c_controller": "controllers",
    # verify
    "Verdict": "verify", "verify_design": "verify", "MonteCarloResult": "verify",
    "run_monte_carlo": "verify", "GateResult": "verify", "check_designs": "verify",
    # report
    "write_report": "report",
    # errors
    "FPControlError": "errors", "DesignError": "errors", "ModelError": "errors",
    "SimulationError": "errors", "EquilibriumError": "errors", "SynthesisError": "errors",
    "MPCError": "errors", "SolverStatusError": "errors", "ExportError": "errors",
    "ReportError": "errors", "SystemDependencyError": "errors",
}

__all__ = ["__version__", *sorted(_WHERE)]


def __getattr__(name: str):
    if name in _SUBMODULES:  # fpcontrol.plot.poles(...) without importing fpcontrol.plot first
        return _importlib.import_module(f".{name}", __name__)
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'fpcontrol' has no attribute {name!r}")
    value = getattr(_importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


_SUBMODULES = frozenset({"plant", "design", "controllers", "verify", "report", "plot", "errors"})


def __dir__():
    return sorted(set(__all__) | _SUBMODULES)
