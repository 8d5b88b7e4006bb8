"""Array back ends that let one definition of the image model run in numpy and CasADi.

The physics in :mod:`fpcontrol.plant.dipole`, :mod:`fpcontrol.plant.rotations` and
:mod:`fpcontrol.plant.interface` is written on *component tuples*: a 3-vector is
``(x, y, z)`` where each component is either a numpy array (any batch shape, broadcasting
over pairs on the last axis) or a CasADi ``SX``/``MX`` column (one entry per pair). Plain
arithmetic (``+ - * /`` and powers) works on both; the few operations that differ (square
root, gathering pairs, summing pairs per target, lifting a per-pose scalar against a
per-pair axis) are the methods of a :class:`Backend`.

Two instances exist: :data:`NUMPY` and :data:`CASADI` (CasADi is imported on first use).
Pass one to the component-tuple methods of :class:`~fpcontrol.plant.interface.Interface`
(``rhs``, ``terms``, ``mechanical_energy``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["NUMPY", "CASADI", "Backend"]


class Backend:
    """Operations that numpy and CasADi spell differently.

    Subclasses implement every method; :data:`NUMPY` and :data:`CASADI` are the two
    instances the package uses. ``name`` is ``"numpy"`` or ``"casadi"``.
    """

    name = "abstract"

    def const(self, a):  # pragma: no cover - interface
        """A constant array ``a`` (float, or one entry per pair) in this back end.

        Parameters
        ----------
        a : float or (P,) array
        """
        raise NotImplementedError

    def sqrt(self, a):  # pragma: no cover - interface
        """Element-wise square root.

        Parameters
        ----------
        a : component
        """
        raise NotImplementedError

    def lift(self, a):  # pragma: no cover - interface
        """A per-pose scalar ``a`` broadcast against a trailing per-pair axis.

        Parameters
        ----------
        a : component
        """
        raise NotImplementedError

    def gather(self, a, index):  # pragma: no cover - interface
        """The entries ``index`` of the per-pair axis of ``a``.

        Parameters
        ----------
        a : component
        index : (P,) int array
        """
        raise NotImplementedError

    def select(self, values, index):  # pragma: no cover - interface
        """Per-pose scalars ``values[index[p]]`` laid out on a per-pair axis.

        Parameters
        ----------
        values : sequence of components or floats
            One per item (per-pose scalars).
        index : (P,) int array
            The item of each pair.
        """
        raise NotImplementedError

    def block_sum(self, a, n_targets: int, n_sources: int):  # pragma: no cover - interface
        """Per-target sums of pairs ordered target-major (pair ``i * n_sources + s``).

        Parameters
        ----------
        a : component
            One entry per pair, ``n_targets * n_sources`` pairs.
        n_targets, n_sources : int
            Block counts.
        """
        raise NotImplementedError

    def block_product_sum(self, a, n_targets: int, n_sources: int):  # pragma: no cover
        """:meth:`block_sum` as a product with the 0/1 matrix of the blocks.

        The same sums in another rounding order; on numpy several times faster than the
        reduction over a short last axis (used where no earlier result must stay bit for
        bit, e.g. the coil pairs).

        Parameters
        ----------
        a : component
            One entry per pair, ``n_targets * n_sources`` pairs.
        n_targets, n_sources : int
            Block counts.
        """
        raise NotImplementedError

    def stack(self, comps):  # pragma: no cover - interface
        """Components stacked on a last axis (numpy) or as columns (CasADi).

        Parameters
        ----------
        comps : sequence of components
        """
        raise NotImplementedError

    def total(self, a):  # pragma: no cover - interface
        """Sum over the per-pair axis.

        Parameters
        ----------
        a : component
        """
        raise NotImplementedError


class _Numpy(Backend):
    name = "numpy"

    def __init__(self):
        self._blocks = {}

    def const(self, a):
        return np.asarray(a, dtype=float)

    def sqrt(self, a):
        return np.sqrt(a)

    def lift(self, a):
        # a per-pose scalar (batch shape ...) against a trailing per-pair axis
        return np.asarray(a)[..., None]

    def gather(self, a, index):
        return a[..., index]

    def select(self, values, index):
        return np.stack(np.broadcast_arrays(*values), axis=-1)[..., index]

    def block_sum(self, a, n_targets, n_sources):
        # pairs are ordered target-major: pair p = i * n_sources + s
        return a.reshape(a.shape[:-1] + (n_targets, n_sources)).sum(axis=-1)

    def block_product_sum(self, a, n_targets, n_sources):
        key = (n_targets, n_sources)
        S = self._blocks.get(key)
        if S is None:
            S = self._blocks[key] = np.kron(np.eye(n_targets), np.ones((n_sources, 1)))
        return a @ S

    def stack(self, comps):
        return np.stack(np.broadcast_arrays(*comps), axis=-1)

    def total(self, a):
        return a.sum(axis=-1)


class _Casadi(Backend):
    name = "casadi"

    def __init__(self):
        self._ca = None

    @property
    def ca(self):
        if self._ca is None:
            import casadi

            self._ca = casadi
        return self._ca

    def const(self, a):
        a = np.asarray(a, dtype=float)
        return self.ca.DM(a.reshape(-1, 1)) if a.ndim else float(a)

    def sqrt(self, a):
        return self.ca.sqrt(a)

    def lift(self, a):
        return a

    def gather(self, a, index):
        index = [int(i) for i in np.asarray(index).ravel()]
        if isinstance(a, float | int):
            return self.ca.DM([a] * len(index))
        if a.shape == (1, 1):
            # indexing a 1x1 with a list gives a row: repeat it as a column instead
            return self.ca.repmat(a, len(index), 1)
        return a[index]

    def select(self, values, index):
        ca = self.ca
        column = ca.vertcat(*[ca.SX(v) if isinstance(v, float | int) else v for v in values])
        return self.gather(column, index)

    def block_sum(self, a, n_targets, n_sources):
        # column-major reshape: element (s, i) is pair i * n_sources + s
        return self.ca.sum1(self.ca.reshape(a, n_sources, n_targets)).T

    def block_product_sum(self, a, n_targets, n_sources):
        return self.block_sum(a, n_targets, n_sources)

    def stack(self, comps):
        ca = self.ca
        return ca.vertcat(*[ca.reshape(c, 1, -1) for c in comps]).T

    def total(self, a):
        return self.ca.sum1(a)


#: The numpy back end: components are arrays of any batch shape.
NUMPY = _Numpy()
#: The CasADi back end: components are ``SX``/``MX`` columns (casadi imported on first use).
CASADI = _Casadi()
