"""Batches of perturbed interfaces: one vectorized model, and the geometry of the batch.

Monte Carlo runs each fly their own perturbed :class:`~fpcontrol.plant.interface.Interface`
(magnet moments, frozen images, superconductor planes, mass, inertia, damping, loads).
:func:`stack_interfaces` turns a sequence of them into one model whose component-tuple
methods (:meth:`~fpcontrol.plant.interface.Interface.rhs`, ``terms``) evaluate run ``i``
with the parameters of interface ``i``, in one vectorized call of the same definition;
:class:`BatchGeometry` measures what ends a run (the smallest magnet-to-surface gap and the
largest magnet excursion from the field-cooled position) with per-run planes.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import ModelError
from .interface import Interface
from .rotations import rotation_matrix_components
from .twobody import TwoBody

__all__ = ["stack_interfaces", "select_runs", "set_run", "BatchGeometry"]


def _signature(itf):
    if isinstance(itf, TwoBody):
        return ("two-body", _signature(itf.interface), itf.mean_motion,
                [(a.name, a.kind, tuple(a.axis)) for a in itf.target_actuators])
    return (itf.n_magnets, itf.n_superconductors, len(itf.coils),
            [(a.name, a.kind, tuple(a.axis), a.magnet, a.coil) for a in itf.actuators])


def _check_same_structure(interfaces, who: str) -> list:
    items = list(interfaces)
    if not items:
        raise ModelError(f"{who} needs at least one interface")
    for k, itf in enumerate(items):
        if not isinstance(itf, Interface | TwoBody):
            raise ModelError(f"{who}: item {k} is a {type(itf).__name__}, not an Interface or a "
                             "TwoBody")
    sig = _signature(items[0])
    for k, itf in enumerate(items):
        if _signature(itf) != sig:
            raise ModelError(f"{who}: interface {k} differs in magnets, superconductors, coils, "
                             "actuators or orbit from interface 0")
    return items


def stack_interfaces(interfaces: Sequence[Interface]) -> Interface:
    """One model that evaluates run ``i`` of a batch with the parameters of ``interfaces[i]``.

    For Monte Carlo: every run has its own perturbed interface (magnet moments, frozen
    images, superconductor planes, mass, inertia), but the dynamics of all runs are
    evaluated in one vectorized call of the same :meth:`Interface.rhs` / :meth:`Interface.terms`
    definition, with the per-run tables stacked on a leading axis.

    Parameters
    ----------
    interfaces : sequence of Interface or of TwoBody
        Same structure: number of magnets, superconductors and coils, and the same
        actuators (for two bodies also the same target actuators and orbit).

    Returns
    -------
    Interface or TwoBody
        A shallow copy of ``interfaces[0]`` whose internal tables have a leading run axis
        (for two bodies: the stacked interface and per-run target masses and inertias).
        Only :meth:`~Interface.dynamics`, :meth:`~Interface.wrench`,
        :meth:`~Interface.magnet_states`, :meth:`~Interface.rhs`,
        :meth:`~Interface.terms` and :meth:`~Interface.field_sources` are meaningful, and
        only with a batch of exactly ``len(interfaces)`` states (one per run, in order; components of shape
        ``(n_runs,)`` for the component-tuple methods). Its ``superconductors`` and
        :meth:`~Interface.gaps` are those of ``interfaces[0]``: measure a batch's gaps with
        :class:`BatchGeometry`.

    Raises
    ------
    ModelError
        An empty sequence, or interfaces of different structure.
    """
    items = _check_same_structure(interfaces, "stack_interfaces")
    if isinstance(items[0], TwoBody):
        return _stack_two_bodies(items)
    first = items[0]

    def comps(attr):
        return tuple(np.stack([getattr(i, attr)[c] for i in items])
                     for c in range(len(getattr(first, attr))))

    def per_run(values):
        return np.array([float(v) for v in values])

    out = copy.copy(first)
    tables = list(_COMPONENT_TABLES)
    if first._n_coil_sources:  # coil images move with perturbed planes
        tables += list(_COIL_TABLES)
    for attr in tables:
        setattr(out, attr, comps(attr))
    if any(i._src_mobile is not None for i in items):  # thermal states: per-run image masks
        ones = np.ones(first._M * first._K)
        out._src_mobile = (np.stack([ones if i._src_mobile is None else i._src_mobile[0]
                                     for i in items]),)
    out.body = _StackedBody(per_run(i.body.mass for i in items),
                            np.stack([i.body.inertia for i in items]))
    out.translational_damping = per_run(i.translational_damping for i in items)
    out.rotational_damping = per_run(i.rotational_damping for i in items)
    for attr in ("_g", "_Fe", "_Te"):
        setattr(out, attr, tuple(per_run(getattr(i, attr)[c] for i in items) for c in range(3)))
    for attr in ("_I", "_Iinv"):
        setattr(out, attr, tuple(tuple(per_run(getattr(i, attr)[r][c] for i in items) for c in range(3))
                                 for r in range(3)))
    return out


#: The per-run tables of a stacked interface (component tuples of (n, ...) arrays).
_COMPONENT_TABLES = ("_b", "_mu", "_src_n", "_src_O", "_frozen_pair_pos", "_frozen_pair_mom",
                     "_frozen_src_pos", "_frozen_src_mom")
_COIL_TABLES = ("_coil_pair_pos", "_coil_pair_base", "_coil_pair_unit")
#: Every attribute of a stacked interface with a leading run axis.
_RUN_TABLES = _COMPONENT_TABLES + _COIL_TABLES + ("_src_mobile", "translational_damping",
                                                  "rotational_damping", "_g", "_Fe", "_Te", "_I",
                                                  "_Iinv")


def _map_runs(value, fn):
    """``fn`` applied to every per-run array of a (nested tuple of) table(s)."""
    if isinstance(value, tuple):
        return tuple(_map_runs(v, fn) for v in value)
    return fn(value)


def _run_tables(stacked):
    """``(owner, attribute)`` of every per-run table of a stacked model."""
    out = []
    itfs = [stacked.interface, stacked] if isinstance(stacked, TwoBody) else [stacked]
    itf = itfs[0]
    for attr in _RUN_TABLES:
        if attr in _COIL_TABLES and not itf._n_coil_sources:
            continue
        if getattr(itf, attr, None) is not None:
            out.append((itf, attr))
    if isinstance(stacked, TwoBody):
        out += [(stacked, "_It"), (stacked, "_Itinv")]
    return out


def select_runs(stacked, index):
    """The runs ``index`` of a :func:`stack_interfaces` batch, as a batch of their own.

    Parameters
    ----------
    stacked : Interface or TwoBody
        A batch from :func:`stack_interfaces`.
    index : (k,) int array
        Runs kept, in the order of the new batch.

    Returns
    -------
    Interface or TwoBody
        A batch of ``k`` runs sharing nothing mutable with ``stacked`` but its per-run
        arrays' values (copies).
    """
    idx = np.asarray(index, dtype=int)
    itf = stacked.interface if isinstance(stacked, TwoBody) else stacked
    new_itf = copy.copy(itf)
    for owner, attr in _run_tables(stacked):
        if owner is itf:
            setattr(new_itf, attr, _map_runs(getattr(itf, attr), lambda a: a[idx]))
    new_itf.body = _StackedBody(itf.body.mass[idx], itf.body.inertia[idx])
    if not isinstance(stacked, TwoBody):
        return new_itf
    out = copy.copy(stacked)
    out.interface = new_itf
    out.target = _StackedBody(stacked.target.mass[idx], stacked.target.inertia[idx])
    for attr in ("_It", "_Itinv"):
        setattr(out, attr, _map_runs(getattr(stacked, attr), lambda a: a[idx]))
    return out


def set_run(stacked, i: int, model) -> None:
    """Replace run ``i`` of a :func:`stack_interfaces` batch by ``model`` (in place).

    For events that change one run's model during a batched run (the cooling event of a
    capture sequence sets that run's frozen images from its pose at that instant).

    Parameters
    ----------
    stacked : Interface or TwoBody
        A batch from :func:`stack_interfaces` (with per-run image masks if ``model`` has
        warm superconductors and the batch was built from field-cooled ones).
    i : int
        The run replaced.
    model : Interface or TwoBody
        Its new model: the structure of the batch.

    Raises
    ------
    ModelError
        ``model`` differs in structure from the batch.
    """
    one = stack_interfaces([model])
    if _signature(one) != _signature(stacked):
        raise ModelError("set_run: the model differs in magnets, superconductors, coils, actuators "
                         "or orbit from the batch")
    src = {attr: getattr(owner, attr) for owner, attr in _run_tables(one)}
    if "_src_mobile" in src and image_interface_of(stacked)._src_mobile is None:
        raise ModelError("set_run: the batch has no per-run image masks (build it from models "
                         "with warm superconductors to replace a run by one)")
    for owner, attr in _run_tables(stacked):
        new = src.get(attr)
        if new is None:  # one's image masks are all ones: no table
            if attr == "_src_mobile":
                getattr(owner, attr)[0][i] = 1.0
            continue

        def put(dst, val):
            dst[i] = val[0]

        _zip_runs(getattr(owner, attr), new, put)
    itf = stacked.interface if isinstance(stacked, TwoBody) else stacked
    m = model.interface if isinstance(model, TwoBody) else model
    itf.body.mass[i] = float(m.body.mass)
    itf.body.inertia[i] = m.body.inertia
    if isinstance(stacked, TwoBody):
        stacked.target.mass[i] = float(model.target.mass)
        stacked.target.inertia[i] = model.target.inertia


def image_interface_of(model):
    return model.interface if isinstance(model, TwoBody) else model


def _zip_runs(dst, src, fn):
    if isinstance(dst, tuple):
        for d, s in zip(dst, src, strict=True):
            _zip_runs(d, s, fn)
    else:
        fn(dst, src)


def _stack_two_bodies(items) -> TwoBody:
    """:func:`stack_interfaces` of two-body models: the interfaces stacked, and per-run
    target masses and inertias."""
    out = copy.copy(items[0])
    out.interface = stack_interfaces([m.interface for m in items])
    out.target = _StackedBody(np.array([float(m.target.mass) for m in items]),
                              np.stack([m.target.inertia for m in items]))
    for attr in ("_It", "_Itinv"):
        setattr(out, attr, tuple(tuple(np.array([float(getattr(m, attr)[r][c]) for m in items])
                                       for c in range(3)) for r in range(3)))
    return out


@dataclass(frozen=True)
class _StackedBody:
    """Per-run mass (n,) kg and inertia (n, 3, 3) kg·m² of :func:`stack_interfaces`."""

    mass: np.ndarray
    inertia: np.ndarray


class BatchGeometry:
    """Gaps and magnet excursions of a batch of runs, each with its own interface.

    Parameters
    ----------
    interfaces : sequence of Interface or of TwoBody
        One per run, same structure (as for :func:`stack_interfaces`); their own
        superconductor planes, magnet positions and field-cooling poses are used. For two
        bodies the chaser's pose relative to the target is measured (target frame).

    Raises
    ------
    ModelError
        An empty sequence, or interfaces of different structure.
    """

    def __init__(self, interfaces: Sequence[Interface]):
        items = _check_same_structure(interfaces, "BatchGeometry")
        self._two_body = items[0] if isinstance(items[0], TwoBody) else None
        if self._two_body is not None:
            items = [m.interface for m in items]
        K = items[0].n_superconductors
        self.normals = np.array([[s.normal for s in i.superconductors] for i in items]).reshape(-1, K, 3)
        self.offsets = np.array([[s.point @ s.normal for s in i.superconductors]
                                 for i in items]).reshape(-1, K)
        self.body_positions = np.array([[m.position for m in i.magnets] for i in items])  # (n, M, 3)
        fc_r = np.array([i.fc_position for i in items])
        fc_q = np.array([i.fc_quaternion for i in items])
        self.field_cooled_positions = self.magnet_positions(fc_r, fc_q)

    def magnet_positions(self, position, quaternion) -> np.ndarray:
        """Inertial magnet positions of every run, m.

        Parameters
        ----------
        position : (n, 3) array, m
            Centre-of-mass position of each run.
        quaternion : (n, 4) array
            Attitude of each run, scalar last; non-zero, need not be unit.

        Returns
        -------
        (n, M, 3) array, m
        """
        q = np.asarray(quaternion, dtype=float)
        R = np.array(rotation_matrix_components(tuple(q[:, i] for i in range(4))))  # (3, 3, n)
        return np.asarray(position, dtype=float)[:, None, :] + np.einsum(
            "ijn,nmj->nmi", R, self.body_positions)

    def measure(self, X):
        """Smallest gap and largest magnet excursion from field cooling, per run.

        Parameters
        ----------
        X : (n, 13) or (n, 26) array
            States of the runs (one per interface, in order).

        Returns
        -------
        gap : (n,) array, m
            Smallest signed distance of any magnet to any of that run's superconductor
            planes (positive in front of the surface).
        excursion : (n,) array, m
            Largest distance of any magnet from its field-cooled position.
        """
        if self._two_body is not None:
            X = self._two_body.relative_states(X)
        p = self.magnet_positions(X[:, 0:3], X[:, 6:10])  # (n, M, 3)
        gaps = np.einsum("nmc,nkc->nmk", p, self.normals) - self.offsets[:, None, :]
        dist = np.linalg.norm(p - self.field_cooled_positions, axis=-1).max(axis=1)
        return gaps.reshape(gaps.shape[0], -1).min(axis=1), dist
