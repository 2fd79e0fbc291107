"""Optional compiled loops for the hot paths (the ``fast`` extra: numba), numpy without it.

Each kernel here does, element by element and in the same order, the IEEE operations of the
numpy code it replaces (``+ - * /``, ``sqrt``, comparisons, and ``exp``, ``asin``, ``atan2``
from the C library, which numpy also calls for float64 on this project's machines), so its
results are the numpy path's bit for bit; the tests run both paths and compare them. What a
kernel saves is numpy's cost per call (about a microsecond on the arrays of a few hundred
elements these paths use) and the temporaries: ``docs/performance.md`` has the measurements.

:func:`kernels` returns the compiled functions, or None when numba is not installed or
``NFDRIVE_NUMBA=0`` is set; every caller then takes its numpy path. The kernels are compiled
on the first call (about two seconds, once per machine: numba caches them beside this file,
or in its user cache when that is not writable), so a controller asks for them when it is
built, never inside a tick.
"""

from __future__ import annotations

import functools
import importlib.util
import os
from types import SimpleNamespace

#: The compiled kernels, by name (the functions of ``nfdrive._numba_kernels``).
Kernels = SimpleNamespace

#: Set to ``0`` to run the numpy paths even where numba is installed.
ENVIRONMENT_SWITCH = "NFDRIVE_NUMBA"


@functools.cache
def kernels() -> Kernels | None:
    """The compiled kernels, or None (no numba, or switched off): see the module's doc."""
    if os.environ.get(ENVIRONMENT_SWITCH, "1") == "0":
        return None
    if importlib.util.find_spec("numba") is None:
        return None
    from nfdrive import _numba_kernels

    return Kernels(
        sigmoid=_numba_kernels.sigmoid,
        euler=_numba_kernels.euler,
        blocked=_numba_kernels.blocked,
        free_travel=_numba_kernels.free_travel,
        free_travel_fused=_numba_kernels.free_travel_fused,
        fma_products=_numba_kernels.fma_products,
        remember=_numba_kernels.remember,
    )
