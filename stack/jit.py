"""Compiled kernels of the per-tick path: one place that configures Numba.

The controller's tick is a few hundred small-array operations (4 contacts, 3-vectors,
16-variable QPs); as numpy calls each costs ~1 µs of interpreter and dispatch overhead,
far more than its arithmetic, and a tick that follows an idle gap (the service between
two observations, the plant step in lockstep) runs them on cold caches.
The concepts' hot inner parts are therefore written as Numba kernels next to the code
they belong to (:mod:`stack.forces`, :mod:`stack.quality`, ...), each with its
explicit signature, compiled when its module is imported (eagerly: never on the first
tick) and cached on disk (``__pycache__``, or ``NUMBA_CACHE_DIR``), so only the first
import on a machine pays the compilation.

Settings (fixed here, the same for every kernel): nopython (``njit``), ``cache=True``,
``nogil=True``, ``fastmath=False`` (IEEE arithmetic: the kernels' results differ from the
numpy formulation they replace only by the order of the sums, ~1e-16 relative),
``error_model="numpy"`` (a division by zero gives inf/NaN like numpy, no exception
inside a kernel; the kernels return a status instead and the Python wrapper raises).
"""

from __future__ import annotations

import numba

#: Keyword settings of every kernel (see the module doc).
SETTINGS = {"cache": True, "nogil": True, "fastmath": False,
            "error_model": "numpy"}


def kernel(signature: str):
    """Decorator: compile the function now for ``signature`` (a Numba signature string),
    with :data:`SETTINGS`."""
    return numba.njit(signature, **SETTINGS)
