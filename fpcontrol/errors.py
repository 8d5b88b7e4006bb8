"""Exception hierarchy of fpcontrol.

Every error a user can provoke with bad input derives from :class:`FPControlError`, so
callers (and the CLI, which maps it to exit code 2) can catch one type. Messages are
single lines that name what was wrong, where, and what is allowed. A machine that lacks
something fpcontrol needs (a system library, an optional package) is not bad input:
:class:`SystemDependencyError`, exit code 3.
"""

from __future__ import annotations

__all__ = [
    "FPControlError",
    "DesignError",
    "ModelError",
    "SimulationError",
    "EquilibriumError",
    "SynthesisError",
    "MPCError",
    "SolverStatusError",
    "ExportError",
    "ReportError",
    "SystemDependencyError",
    "CampaignError",
]


class FPControlError(Exception):
    """Base class of all errors raised on purpose by fpcontrol."""


class DesignError(FPControlError, ValueError):
    """A design file or a design built in code is invalid.

    The message names the file (when there is one), the key, the value and what is allowed,
    for example ``designs/cubesat.toml: [body] mass_kg = -3 must be > 0``.
    """


class ModelError(FPControlError, ValueError):
    """A model was called with arguments of the wrong shape or non-finite values."""


class SimulationError(FPControlError, RuntimeError):
    """A simulation could not be carried out (integrator failure, diverging state)."""


class EquilibriumError(FPControlError, RuntimeError):
    """No static equilibrium exists inside the pinning well, or it is unstable."""


class SynthesisError(DesignError):
    """A controller cannot be synthesized for this design (uncontrollable or undetectable
    modes, a Riccati solver failure, an unstable closed loop, a bad sample time).

    A :class:`DesignError`, so the CLI reports it in one line with exit code 2; the message
    names the file and key to change and how.
    """


class MPCError(FPControlError, ValueError):
    """The MPC cannot be built from these data, or a step was called with bad arguments."""


class SolverStatusError(FPControlError, RuntimeError):
    """A solver returned a status code that its table in
    :mod:`fpcontrol.controllers.status` does not map (a new solver version, or a controller
    whose step reports something other than a :class:`~fpcontrol.controllers.status.SolveStatus`).
    """


class ExportError(FPControlError, OSError):
    """An export directory cannot be written or read back."""


class ReportError(FPControlError, RuntimeError):
    """A report could not be rendered or written."""


class SystemDependencyError(FPControlError, OSError):
    """The environment lacks a library or package that this step needs (not bad input).

    Raised before any long computation starts; the message names the library and what
    provides it, e.g. the Debian package of a missing shared library. The CLI maps it to
    exit code 3.
    """


class CampaignError(FPControlError, RuntimeError):
    """A campaign cannot run: an unreachable scheduler, a store directory of another
    campaign, a bad sweep parameter, a chunk that kept killing its workers."""
