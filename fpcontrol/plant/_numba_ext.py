"""numba's view of the scalar back end (imported only where numba is; see ``compiled.py``).

:data:`fpcontrol.plant.compiled.SCALAR` is typed as :class:`ScalarBackendType`, an opaque
value whose ``sqrt`` method is ``math.sqrt``, so that the component-tuple formulas of
:mod:`fpcontrol.plant.dipole` (which call ``be.sqrt``) compile unchanged. The type lives at
module level so that numba's on-disk cache can pickle signatures that mention it.
"""

from __future__ import annotations

import math

from numba.core import types as nbtypes
from numba.extending import NativeValue, models, overload_method, register_model, typeof_impl, unbox

from .compiled import _ScalarBackend

__all__: list[str] = []


class ScalarBackendType(nbtypes.Type):
    """numba type of :data:`fpcontrol.plant.compiled.SCALAR`."""

    def __init__(self):
        super().__init__(name="fpcontrol.ScalarBackend")


scalar_backend_type = ScalarBackendType()


@typeof_impl.register(_ScalarBackend)
def _typeof(val, c):
    return scalar_backend_type


register_model(ScalarBackendType)(models.OpaqueModel)


@unbox(ScalarBackendType)
def _unbox(typ, obj, c):
    return NativeValue(c.context.get_dummy_value())


@overload_method(ScalarBackendType, "sqrt", inline="always")
def _sqrt(be, a):
    return lambda be, a: math.sqrt(a)
