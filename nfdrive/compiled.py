"""Optional compiled loops for the hot paths (the ``fast`` extra: numba), numpy without it.

Each kernel here does, element by element and in the same order, the IEEE operations of the
numpy code it replaces (``+ - * /``, ``sqrt``, comparisons, and ``exp``, ``asin``, ``atan2``,
``cos``, ``sin`` from the C library, which numpy also calls for float64 on this project's
machines), so its results are the numpy path's bit for bit; the tests run both paths and
compare them. The one exception is ``fast_sigmoid``, for the large fields only (below,
``FAST_EXP_MIN``). What a kernel saves is numpy's cost per call (about a microsecond on the
arrays of a few hundred elements these paths use) and the temporaries: ``docs/performance.md``
has the measurements.

:func:`kernels` returns the compiled functions, or None when numba is not installed or
``NFDRIVE_NUMBA=0`` is set; every caller then takes its numpy path. The kernels are compiled
on the first call (about two seconds, once per machine: numba caches them beside this file,
or in its user cache when that is not writable; where neither is, numpy does the job), so a
controller asks for them when it is built, never inside a tick.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.util
import logging
import os
import sys
import sysconfig
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np

from nfdrive.interfaces import FloatArray

#: The compiled kernels, by name (the functions of ``nfdrive._numba_kernels``).
Kernels = SimpleNamespace

#: Set to ``0`` to run the numpy paths even where numba is installed.
ENVIRONMENT_SWITCH = "NFDRIVE_NUMBA"

#: The range the fast exponential (``fast_sigmoid``, ``fast_exp``: a vectorised polynomial
#: within 1 ulp of the C library's ``exp``, the large fields' only, see
#: ``nfdrive.field.dynamics.FAST_EXP_MIN_NEURONS``) is used on: the sigmoid's clip at 60 above,
#: and -40 below, where exp(-40) = 4.2e-18 is less than half an ulp of 1, so that
#: ``1 + exp(x)`` is 1.0 there as for any lower x.
FAST_EXP_MIN = -40.0
FAST_EXP_MAX = 60.0
#: The fast exponential against the C library's over that range, in ulp: 1 (the largest
#: difference in 35 million values, ``docs/performance.md`` part 7; ``tests/test_field.py``).
FAST_EXP_ULP = 1
#: ``fast_sigmoid`` against ``sigmoid``, relative: the exponential's 1 ulp (2^-52 relative at
#: most) carried through ``1 / (1 + e)`` (which scales it by ``e / (1 + e) < 1``) and that
#: expression's two roundings on each side: 2^-52 + 4 x 2^-53 = 3 x 2^-52.
FAST_SIGMOID_RELATIVE = 3.0 * 2.0**-52


@functools.cache
def kernels() -> Kernels | None:
    """The compiled kernels, or None (no numba, or switched off): see the module's doc."""
    if os.environ.get(ENVIRONMENT_SWITCH, "1") == "0":
        return None
    if importlib.util.find_spec("numba") is None:
        return None
    try:
        from nfdrive import _numba_kernels
    except ImportError:  # a numba that does not work with this numpy: numpy does the job
        return None
    except RuntimeError as exc:  # numba's "cannot cache function ...: no locator available"
        # Neither beside this file nor in the user's cache can numba write (a read-only
        # install, a read-only home): numpy does the job, bit for bit, only slower.
        logging.getLogger(__name__).warning("compiled kernels off: %s", exc)
        return None

    if not _same_library_functions(_numba_kernels.library_functions):
        return None
    return Kernels(
        sigmoid=_numba_kernels.sigmoid,
        fast_sigmoid=_numba_kernels.fast_sigmoid,
        fast_exp=_numba_kernels.fast_exp,
        euler=_numba_kernels.euler,
        field_step=_numba_kernels.field_step,
        inverse_kinematics=_numba_kernels.inverse_kinematics,
        forward_kinematics=_numba_kernels.forward_kinematics,
        link_clearances=_numba_kernels.link_clearances,
        blocked=_numba_kernels.blocked,
        paper_stimulus=_numba_kernels.paper_stimulus,
        free_travel=_numba_kernels.free_travel,
        free_travel_fused=_numba_kernels.free_travel_fused,
        fma_products=_numba_kernels.fma_products,
        remember=_numba_kernels.remember,
        visit_cells=_numba_kernels.visit_cells,
        visit_penalty=_numba_kernels.visit_penalty,
        plus_stimulus=_numba_kernels.plus_stimulus,
    )


def _same_library_functions(
    compiled_functions: Callable[[FloatArray, FloatArray, FloatArray], None],
) -> bool:
    """Whether the C library functions the kernels call give numpy's float64 results here.

    numpy calls the C library for these on most machines, but has its own vectorised
    versions on some (AVX-512): there its results differ in the last bit, and the kernels
    would not be the numpy paths' equals. Checked on 20000 values over the ranges the paths
    use; any difference turns every kernel off.
    """
    rng = np.random.default_rng(17)
    x = np.concatenate([rng.uniform(-60.0, 60.0, 10000), rng.uniform(-8.0, 8.0, 10000)])
    y = rng.uniform(-1.0, 1.0, size=(x.shape[0],))
    out = np.empty((6, x.shape[0]))
    compiled_functions(x, y, out)
    return bool(
        np.array_equal(out[0], np.exp(x))
        and np.array_equal(out[1], np.arcsin(y))
        and np.array_equal(out[2], np.hypot(x, y))
        and np.array_equal(out[3], np.arctan2(y, x))
        and np.array_equal(out[4], np.cos(x))
        and np.array_equal(out[5], np.sin(x))
    )


class _UFuncHead(ctypes.Structure):
    """The head of numpy's ``PyUFuncObject`` (``numpy/ufuncobject.h``, public C API, the
    same in every numpy 2 release): enough to find a ufunc's C inner loops."""

    _fields_ = [
        ("ob_refcnt", ctypes.c_ssize_t),
        ("ob_type", ctypes.c_void_p),
        ("nin", ctypes.c_int),
        ("nout", ctypes.c_int),
        ("nargs", ctypes.c_int),
        ("identity", ctypes.c_int),
        ("functions", ctypes.POINTER(ctypes.c_void_p)),
        ("data", ctypes.c_void_p),
        ("ntypes", ctypes.c_int),
        ("reserved1", ctypes.c_int),
        ("name", ctypes.c_char_p),
        ("types", ctypes.POINTER(ctypes.c_ubyte)),
    ]


def gufunc_loop(ufunc: Any, dtypes: tuple[type, ...]) -> int | None:
    """The address of ``ufunc``'s C inner loop for ``dtypes`` (one per argument), or None.

    For the kernels that call numpy's pocketfft loops directly (``field_step``): the loop is
    the very code the ufunc's call runs, so the results are its own. Only a ufunc whose head
    reads back as itself (its name, argument counts and type table) is used, and only without
    per-loop data (``data`` NULL, as pocketfft's real transforms have it); the caller checks
    the results against the ufunc's own before it relies on them.
    """
    if (
        not isinstance(ufunc, np.ufunc)
        or not "2.0.0" <= np.lib.NumpyVersion(np.__version__) < "3.0.0"
        or sys.implementation.name != "cpython"  # where id() is the object's address
        # The object head above is a release build's with the GIL: a debug build
        # (Py_TRACE_REFS adds two pointers) or a free-threaded one lays it out otherwise.
        or hasattr(sys, "gettotalrefcount")
        or sysconfig.get_config_var("Py_GIL_DISABLED")
    ):
        return None
    head = _UFuncHead.from_address(id(ufunc))
    nargs = len(dtypes)
    if (
        head.nin != ufunc.nin
        or head.nout != ufunc.nout
        or head.nargs != nargs
        or head.ntypes != ufunc.ntypes
        or head.name != ufunc.__name__.encode()
        or head.data
    ):
        return None
    wanted = [np.dtype(dtype).num for dtype in dtypes]
    for index in range(head.ntypes):
        if [head.types[index * nargs + k] for k in range(nargs)] == wanted:
            address = head.functions[index]
            return int(address) if address else None
    return None
