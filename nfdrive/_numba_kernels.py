# mypy: disable-error-code="call-arg,call-overload,no-untyped-call,var-annotated,unreachable"
# (numba's decorators and intrinsics are typed for Python callers, not for kernels that call
# each other; the kernels' arithmetic is checked by the tests against the numpy paths.)
"""The numba kernels of :mod:`nfdrive.compiled` (imported only through it, numba installed).

They keep the GIL (no ``nogil``), as numpy does on arrays this small: a kernel of a few
microseconds that released it would wait, to take it back, for whichever thread took it
meanwhile (up to the interpreter's 5 ms switch interval): in the CAN arm's real-time tests
that made the controller's tick 2 ms and the joint positions stale.

Each names the numpy code it replaces; the order of the floating-point operations is that
code's, so the results are the same bit for bit (numba contracts nothing into fused
multiply-adds unless told to, and calls the C library's ``exp``, ``asin``, ``atan2``, ``cos``
and ``sin``).
"""

from __future__ import annotations

import math
import types
from typing import NamedTuple

import numba
import numpy as np
from llvmlite import ir
from numba.extending import intrinsic, overload

from nfdrive.compiled import FAST_EXP_MAX, FAST_EXP_MIN
from nfdrive.kinematics import arm as _arm

_F8 = numba.float64
_VECTOR = _F8[:]
_MATRIX = _F8[:, :]
#: Inputs are read-only arrays (a writable one converts): scans come read-only.
_IN = numba.types.Array(_F8, 1, "A", readonly=True)
_IN2 = numba.types.Array(_F8, 2, "A", readonly=True)
_IN_INT = numba.types.Array(numba.int64, 1, "A", readonly=True)
#: Contiguous arrays, for the loops that LLVM is to vectorise (it does not on any-layout ones).
_VECTOR_C = _F8[::1]
_IN_C = numba.types.Array(_F8, 1, "C", readonly=True)


@intrinsic
def _fma(typingctx, a, b, c):  # type: ignore[no-untyped-def]
    """``a * b + c`` rounded once (LLVM's ``llvm.fma.f64``: the instruction, or libm's fma)."""
    del typingctx
    signature = numba.float64(numba.float64, numba.float64, numba.float64)

    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        double = ir.DoubleType()
        fma = builder.module.declare_intrinsic(
            "llvm.fma", [double], ir.FunctionType(double, [double, double, double])
        )
        return builder.call(fma, args)

    return signature, codegen


@numba.njit(cache=True, error_model="numpy")
def _blas_dot(directions, i, points, j, single):  # type: ignore[no-untyped-def]
    """Row ``i`` of ``directions`` dot row ``j`` of ``points`` as OpenBLAS computes it in
    ``directions @ points.T`` on a CPU with FMA: ``fma(d1, p1, d0 p0)`` in a product with two
    columns and more (dgemm), ``fma(d0, p0, d1 p1)`` with a single one (dgemv, which numpy
    calls for it)."""
    if single:
        return _fma(directions[i, 0], points[j, 0], directions[i, 1] * points[j, 1])
    return _fma(directions[i, 1], points[j, 1], directions[i, 0] * points[j, 0])


@numba.njit(_F8[:, :](_IN2, _IN2), cache=True, error_model="numpy")
def fma_products(directions, points):  # type: ignore[no-untyped-def]
    """``directions @ points.T`` by :func:`_blas_dot`. Compared with the BLAS product before
    it replaces it (:func:`nfdrive.control.planar_plus.fused_products_match`)."""
    out = np.empty((directions.shape[0], points.shape[0]))
    single = points.shape[0] == 1
    for i in range(directions.shape[0]):
        for j in range(points.shape[0]):
            out[i, j] = _blas_dot(directions, i, points, j, single)
    return out


@numba.njit(numba.void(_IN, _F8, _VECTOR), cache=True, error_model="numpy")
def sigmoid(activation, minus_beta, out):  # type: ignore[no-untyped-def]
    """``NeuralField._sigmoid``: ``1 / (1 + exp(min(-beta u, 60)))`` into ``out``."""
    for i in range(activation.shape[0]):
        x = activation[i] * minus_beta
        if x > 60.0:
            x = 60.0
        out[i] = 1.0 / (math.exp(x) + 1.0)


@intrinsic
def _bits(typingctx, x):  # type: ignore[no-untyped-def]
    """The IEEE bits of the float64 ``x`` as an unsigned 64-bit integer (a bit cast)."""
    del typingctx

    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        return builder.bitcast(args[0], ir.IntType(64))

    return numba.uint64(numba.float64), codegen


@intrinsic
def _from_bits(typingctx, bits):  # type: ignore[no-untyped-def]
    """The float64 whose IEEE bits are the unsigned 64-bit integer ``bits`` (a bit cast)."""
    del typingctx

    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        return builder.bitcast(args[0], ir.DoubleType())

    return numba.float64(numba.uint64), codegen


#: The reduction of :func:`_fast_exp`: ``x = k ln2 + r``. ``_LN2_HI`` is ln 2 with its low 32
#: bits cleared (fdlibm's ``ln2HI``), so ``k * _LN2_HI`` is exact for ``|k| < 2^20``; ``_LN2_LO``
#: is the rest. ``_SHIFT`` (1.5 * 2^52) rounds ``x / ln 2`` to the integer ``k`` in its low bits.
_INV_LN2 = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_SHIFT = 6755399441055744.0
#: Taylor coefficients 1/k! of exp for k = 2..13: on |r| <= ln2 / 2 the first term left out,
#: r^14 / 14!, is below 4e-18 (0.02 ulp of the result).
_C2, _C3, _C4, _C5, _C6, _C7, _C8, _C9, _C10, _C11, _C12, _C13 = (
    1.0 / math.factorial(k) for k in range(2, 14)
)


@numba.njit(cache=True, error_model="numpy")
def _fast_exp(x):  # type: ignore[no-untyped-def]
    """``exp(x)`` for ``FAST_EXP_MIN <= x <= FAST_EXP_MAX`` in plain arithmetic that LLVM
    vectorises (the C library's ``exp`` is one call per value, 5.5-6 ns here): ``x = k ln2 + r``,
    ``exp(r)`` by its Taylor polynomial to r^13 (Estrin's scheme, explicit fused multiply-adds:
    the same bits on every CPU), times ``2^k`` built in the exponent's bits. Within 1 ulp of the
    C library's ``exp`` on that range (``tests/test_field.py`` checks it), not its bits: the
    large fields only (``nfdrive.field.dynamics.FAST_EXP_MIN_NEURONS``)."""
    t = x * _INV_LN2 + _SHIFT
    k = t - _SHIFT
    r = (x - k * _LN2_HI) - k * _LN2_LO
    r2 = r * r
    r4 = r2 * r2
    c2_5 = _fma(_fma(_C5, r, _C4), r2, _fma(_C3, r, _C2))
    c6_9 = _fma(_fma(_C9, r, _C8), r2, _fma(_C7, r, _C6))
    c10_13 = _fma(_fma(_C13, r, _C12), r2, _fma(_C11, r, _C10))
    c2_13 = _fma(_fma(c10_13, r4, c6_9), r4, c2_5)
    # 2^k: the exponent field k + 1023 where t's low bits hold k (the shift's low 12 bits are 0).
    scale = _from_bits((_bits(t) + numba.uint64(1023)) << numba.uint64(52))
    return (1.0 + _fma(r2, c2_13, r)) * scale


@numba.njit(numba.void(_IN_C, _VECTOR_C), cache=True, error_model="numpy")
def fast_exp(x, out):  # type: ignore[no-untyped-def]
    """:func:`_fast_exp` of each value (for measuring it against the C library's)."""
    for i in range(x.shape[0]):
        out[i] = _fast_exp(x[i])


@numba.njit(numba.void(_IN_C, _F8, _VECTOR_C), cache=True, error_model="numpy")
def fast_sigmoid(activation, minus_beta, out):  # type: ignore[no-untyped-def]
    """:func:`sigmoid` by :func:`_fast_exp` (its argument also clipped at ``FAST_EXP_MIN``,
    which changes no result: see there), on contiguous arrays, so that LLVM vectorises it."""
    for i in range(activation.shape[0]):
        x = activation[i] * minus_beta
        if x > FAST_EXP_MAX:  # comparisons, not min and max: a NaN stays a NaN
            x = FAST_EXP_MAX
        if x < FAST_EXP_MIN:
            x = FAST_EXP_MIN
        out[i] = 1.0 / (_fast_exp(x) + 1.0)


@numba.njit(numba.void(_VECTOR, _IN, _F8, _IN, _F8), cache=True, error_model="numpy")
def euler(activation, stimulus, resting_level, lateral, ratio):  # type: ignore[no-untyped-def]
    """``NeuralField.step``'s update: ``u += (((s - u) - h) + lateral) * ratio``."""
    for i in range(activation.shape[0]):
        activation[i] += (((stimulus[i] - activation[i]) - resting_level) + lateral[i]) * ratio


@intrinsic
def _gufunc_loop(typingctx, address, args, dimensions, steps):  # type: ignore[no-untyped-def]
    """Call the C inner loop of a gufunc at ``address`` (numpy's ``PyUFuncGenericFunction``:
    ``void (char **args, npy_intp *dimensions, npy_intp *steps, void *data)``, ``data``
    NULL) on the pointers in ``args``: what the gufunc's ``__call__`` does for one
    transform, without its argument parsing, type resolution and iterator."""
    del typingctx
    signature = numba.void(numba.intp, numba.intp, numba.intp, numba.intp)

    def codegen(context, builder, sig, values):  # type: ignore[no-untyped-def]
        byte_pointer = ir.IntType(8).as_pointer()
        index_pointer = ir.IntType(64).as_pointer()
        loop_type = ir.FunctionType(
            ir.VoidType(), [byte_pointer.as_pointer(), index_pointer, index_pointer, byte_pointer]
        )
        loop = builder.inttoptr(values[0], loop_type.as_pointer())
        builder.call(
            loop,
            [
                builder.inttoptr(values[1], byte_pointer.as_pointer()),
                builder.inttoptr(values[2], index_pointer),
                builder.inttoptr(values[3], index_pointer),
                ir.Constant(byte_pointer, None),
            ],
        )
        return context.get_dummy_value()

    return signature, codegen


@numba.njit(cache=True, error_model="numpy")
def _transform(loop, source, factor, target, pointers, shape, strides, scratch):  # type: ignore[no-untyped-def]
    """One 1-D transform through a pocketfft gufunc loop (``(n),()->(m)``, one outer
    iteration, contiguous arrays), as ``loop(source, factor, out=target)`` calls it."""
    scratch[0] = factor
    pointers[0], pointers[1], pointers[2] = (
        source.ctypes.data,
        scratch.ctypes.data,
        target.ctypes.data,
    )
    shape[0], shape[1], shape[2] = 1, source.shape[0], target.shape[0]
    strides[0], strides[1], strides[2] = 0, 0, 0
    strides[3], strides[4] = source.itemsize, target.itemsize
    _gufunc_loop(loop, pointers.ctypes.data, shape.ctypes.data, strides.ctypes.data)


@numba.njit(
    numba.void(
        _VECTOR_C,
        _IN,
        _VECTOR_C,
        numba.complex128[:],
        numba.types.Array(numba.complex128, 1, "A", readonly=True),
        _VECTOR,
        _F8,
        _F8,
        _F8,
        _F8,
        numba.intp,
        numba.intp,
        numba.boolean,
    ),
    cache=True,
    error_model="numpy",
)
def field_step(  # type: ignore[no-untyped-def]
    activation,
    stimulus,
    output,
    spectrum,
    kernel_hat,
    lateral,
    resting_level,
    ratio,
    minus_beta,
    inverse_scale,
    forward_loop,
    inverse_loop,
    fast_exp,
):
    """``NeuralField.step`` with the sigmoid output on ``CirculantInteraction``'s gufuncs, in
    one call: :func:`sigmoid`, the forward transform (numpy's own loop at
    ``forward_loop``), the product with the kernel's spectrum as numpy's complex multiply
    computes it here (``fma(ar, br, -(ai bi))``, ``fma(ar, bi, ai br)``: checked against it
    when a field is built, ``NeuralField``), the inverse transform, :func:`euler`. With
    ``fast_exp`` the sigmoid is :func:`fast_sigmoid` (the large fields only)."""
    if fast_exp:
        fast_sigmoid(activation, minus_beta, output)
    else:
        sigmoid(activation, minus_beta, output)
    pointers = np.empty(3, dtype=np.intp)
    shape = np.empty(3, dtype=np.intp)
    strides = np.empty(5, dtype=np.intp)
    scratch = np.empty(1)
    _transform(forward_loop, output, 1.0, spectrum, pointers, shape, strides, scratch)
    for k in range(spectrum.shape[0]):
        ar, ai = spectrum[k].real, spectrum[k].imag
        br, bi = kernel_hat[k].real, kernel_hat[k].imag
        spectrum[k] = complex(_fma(ar, br, -(ai * bi)), _fma(ar, bi, ai * br))
    _transform(inverse_loop, spectrum, inverse_scale, lateral, pointers, shape, strides, scratch)
    euler(activation, stimulus, resting_level, lateral, ratio)


@numba.njit(cache=True, error_model="numpy")
def _mark_blocked(angles, yaw, ranges, radius, threshold, widths, has_widths, out):  # type: ignore[no-untyped-def]
    """``nfdrive.control.planar.blocked_directions`` of the beams at ``angles + yaw`` into
    ``out`` (``n`` booleans, all false on entry): each close beam marks its index interval
    directly instead of by a difference array; the intervals are computed as there."""
    n = out.shape[0]
    two_pi = 2.0 * math.pi
    step = two_pi / n
    for b in range(ranges.shape[0]):
        d = ranges[b]
        if not d < threshold:
            continue
        ratio = radius / d
        if ratio < 0.0:
            ratio = 0.0
        if ratio > 1.0:
            ratio = 1.0
        half = math.asin(ratio)
        if has_widths:
            half = min(half + 0.5 * widths[b], math.pi)
        # np.mod's result (the C fmod, moved into the divisor's sign; +0 for 0): Python's
        # float modulo, which numba implements as CPython does.
        centre = (angles[b] + yaw) % two_pi
        centre = centre / step
        width = half / step
        low, high = centre - width - 1e-9, centre + width + 1e-9
        if not (math.isfinite(low) and math.isfinite(high)):
            raise ValueError("a beam's angle or width is not finite")
        lo = math.ceil(low) + n
        hi = math.floor(high) + n
        for index in range(lo, hi + 1):
            out[index % n] = True


@numba.njit(
    numba.void(_IN, _IN, _F8, _F8, _IN, numba.boolean, numba.boolean[:]),
    cache=True,
    error_model="numpy",
)
def blocked(angles, ranges, radius, threshold, widths, has_widths, out):  # type: ignore[no-untyped-def]
    """:func:`_mark_blocked` of world-frame angles."""
    _mark_blocked(angles, 0.0, ranges, radius, threshold, widths, has_widths, out)


@numba.njit(
    numba.void(_IN, _IN, _F8, _IN, _F8, _F8, _IN, numba.boolean, _F8, _VECTOR),
    cache=True,
    error_model="numpy",
)
def paper_stimulus(  # type: ignore[no-untyped-def]
    target, angles, yaw, ranges, radius, threshold, widths, has_widths, level, out
):
    """``PlanarController._fill_stimulus``: the target term, ``level`` where a beam at
    ``angles + yaw`` blocks (:func:`_mark_blocked`)."""
    blocked = np.zeros(out.shape[0], dtype=np.bool_)
    _mark_blocked(angles, yaw, ranges, radius, threshold, widths, has_widths, blocked)
    for i in range(out.shape[0]):
        out[i] = level if blocked[i] else target[i]


@numba.njit(cache=True, error_model="numpy")
def _nearer(nearest, i, a, d2, radii, bounds):  # type: ignore[no-untyped-def]
    """Direction ``i``'s travel to one point (``a`` along it, ``d2`` its squared distance),
    for every radius, into ``nearest[:, i]`` where it is nearer (the free travel kernels')."""
    perp2 = d2 - a * a
    for r in range(radii.shape[0]):
        # The root is at most about the radius (a rounding above it, far below 1e-9): no
        # travel here below a - radius - 1e-9.
        if a - radii[r] - 1e-9 >= nearest[r, i]:
            continue
        lateral = radii[r] * radii[r] - perp2
        if lateral > 0.0 and d2 < bounds[r]:
            travel = a - math.sqrt(lateral)
            if travel < nearest[r, i]:
                nearest[r, i] = travel


@numba.njit(cache=True, error_model="numpy")
def _window(points, j, d2, widest, margin, steps_per_rad, n):  # type: ignore[no-untyped-def]
    """The directions point ``j`` (``d2`` its squared distance) can block, as the index before
    the first and their count (the free travel kernels')."""
    distance = math.sqrt(d2)
    half = (math.asin(widest / max(distance, widest)) + margin) * steps_per_rad
    centre = math.atan2(points[j, 1], points[j, 0]) * steps_per_rad
    lo = math.floor(centre - half)
    count = min(math.ceil(centre + half) - lo + 1, n)
    return lo % n - 1, count


@numba.njit(cache=True, error_model="numpy")
def _clamped_into(outs, nearest):  # type: ignore[no-untyped-def]
    """``outs = min(outs, max(nearest, 0))``, element by element."""
    for r in range(outs.shape[0]):
        for i in range(outs.shape[1]):
            travel = nearest[r, i]
            if travel < 0.0:
                travel = 0.0
            if travel < outs[r, i]:
                outs[r, i] = travel


@numba.njit(
    numba.void(_IN2, _IN2, _IN, _IN, _IN, _F8, _F8, _MATRIX),
    cache=True,
    error_model="numpy",
)
def free_travel(along, points, dist2, radii, bounds, widest, margin, outs):  # type: ignore[no-untyped-def]
    """``nfdrive.control.planar_plus.free_travels``' test over each point's interval of
    directions, for every radius ``radii[r]`` (points with ``dist2 >= bounds[r]`` are beyond
    that radius's reach) into ``outs[r]`` (the horizon on entry). ``along`` is the BLAS
    product of the directions and the points (kept: a product here would differ in the last
    bit from its fused multiply-adds)."""
    n = along.shape[0]
    count_r = radii.shape[0]
    steps_per_rad = n / (2.0 * math.pi)
    nearest = np.full((count_r, n), np.inf)
    # Nearest points first: a pair whose travel cannot beat the nearest so far is skipped
    # before its root (the minimum does not depend on the order).
    for j in np.argsort(dist2):
        d2 = dist2[j]
        i, count = _window(points, j, d2, widest, margin, steps_per_rad, n)
        for _ in range(count):
            i = i + 1 if i + 1 < n else 0  # (lo + c) mod n, without a division per pair
            a = along[i, j]
            if not a > 0.0:
                continue
            _nearer(nearest, i, a, d2, radii, bounds)
    _clamped_into(outs, nearest)


@numba.njit(
    numba.void(_IN2, _IN2, _IN, _IN, _IN, _F8, _F8, _F8, _MATRIX),
    cache=True,
    error_model="numpy",
)
def free_travel_fused(  # type: ignore[no-untyped-def]
    directions, points, dist2, radii, bounds, bounds_widest, widest, margin, outs
):
    """:func:`free_travel` over all ``points``, those with ``dist2 >= bounds_widest`` (the
    widest radius's bound) skipped here, with each dot product computed where it is needed, as
    BLAS does (:func:`fma_products`), instead of read from the whole product."""
    n = directions.shape[0]
    near = 0
    for j in range(points.shape[0]):
        if dist2[j] < bounds_widest:
            near += 1
    single = near == 1  # the product the reference takes is then a matrix-vector one
    count_r = radii.shape[0]
    steps_per_rad = n / (2.0 * math.pi)
    nearest = np.full((count_r, n), np.inf)
    # Nearest points first: a pair whose travel cannot beat the nearest so far is skipped
    # before its root (the minimum does not depend on the order).
    for j in np.argsort(dist2):
        d2 = dist2[j]
        if not d2 < bounds_widest:  # beyond the horizon for every radius
            continue
        i, count = _window(points, j, d2, widest, margin, steps_per_rad, n)
        for _ in range(count):
            i = i + 1 if i + 1 < n else 0  # (lo + c) mod n, without a division per pair
            a = _blas_dot(directions, i, points, j, single)
            if not a > 0.0:
                continue
            _nearer(nearest, i, a, d2, radii, bounds)
    _clamped_into(outs, nearest)


@numba.njit(
    numba.types.Tuple((numba.boolean, _MATRIX, numba.int64[:]))(
        _IN,
        _IN,
        _F8,
        _F8,
        _F8,
        _IN2,
        _IN_INT,
        numba.int64,
        _F8,
        _F8,
        _F8,
        numba.int64,
    ),
    cache=True,
    error_model="numpy",
)
def remember(  # type: ignore[no-untyped-def]
    ranges, angles, yaw, x, y, old_points, old_seen, now_ns, max_age_ns, radius, cell, per_row
):
    """``PlanarPlusController._remember``'s merge: this scan's points (``x + r cos(a + yaw)``,
    ``y + r sin(a + yaw)`` of its finite ranges, the C library's cos and sin being numpy's
    here, :mod:`nfdrive.compiled`) before the remembered ones, those too old or too far
    dropped, one per grid cell (the first) in the cells' lexicographic order, through a table
    of the cells' box.
    ``(False, ...)`` when the box has more than ``per_row`` cells per point (the caller then
    sorts, as :func:`~nfdrive.control.planar_plus.first_per_cell` does)."""
    fresh = ranges.shape[0]
    total = fresh + old_points.shape[0]
    px = np.empty(total)
    py = np.empty(total)
    seen = np.empty(total, dtype=np.int64)
    ix = np.empty(total, dtype=np.int64)
    iy = np.empty(total, dtype=np.int64)
    kept = 0
    for i in range(total):
        if i < fresh:
            if not math.isfinite(ranges[i]):  # a miss: no point
                continue
            world = angles[i] + yaw
            a, b, s = x + ranges[i] * math.cos(world), y + ranges[i] * math.sin(world), now_ns
        else:
            a, b, s = old_points[i - fresh, 0], old_points[i - fresh, 1], old_seen[i - fresh]
        if (now_ns - s) <= max_age_ns and math.hypot(a - x, b - y) <= radius:
            px[kept], py[kept], seen[kept] = a, b, s
            ix[kept], iy[kept] = math.floor(a / cell), math.floor(b / cell)
            kept += 1
    if kept == 0:
        return True, np.empty((0, 2)), np.empty(0, dtype=np.int64)
    x0, x1, y0, y1 = ix[0], ix[0], iy[0], iy[0]
    for t in range(kept):
        x0, x1 = min(x0, ix[t]), max(x1, ix[t])
        y0, y1 = min(y0, iy[t]), max(y1, iy[t])
    width = y1 - y0 + 1
    if float(x1 - x0 + 1) * float(width) > per_row * kept:
        return False, np.empty((0, 2)), np.empty(0, dtype=np.int64)
    size = (x1 - x0 + 1) * width
    table = np.full(size, kept, dtype=np.int64)
    for t in range(kept):
        key = (ix[t] - x0) * width + iy[t] - y0
        if table[key] == kept:
            table[key] = t
    count = 0
    for key in range(size):
        if table[key] < kept:
            count += 1
    points = np.empty((count, 2))
    stamps = np.empty(count, dtype=np.int64)
    row = 0
    for key in range(size):
        t = table[key]
        if t < kept:
            points[row, 0], points[row, 1], stamps[row] = px[t], py[t], seen[t]
            row += 1
    return True, points, stamps


@numba.njit(numba.void(_IN, _IN, _MATRIX), cache=True, error_model="numpy")
def library_functions(x, y, out):  # type: ignore[no-untyped-def]
    """The C library functions the kernels call, on ``x`` (and ``y``), into the rows of
    ``out``: exp, asin, hypot, atan2, cos, sin (compared with numpy's by
    :mod:`nfdrive.compiled`)."""
    for i in range(x.shape[0]):
        out[0, i] = math.exp(x[i])
        out[1, i] = math.asin(y[i])
        out[2, i] = math.hypot(x[i], y[i])
        out[3, i] = math.atan2(y[i], x[i])
        out[4, i] = math.cos(x[i])
        out[5, i] = math.sin(x[i])


@numba.njit(
    numba.types.UniTuple(numba.int64, 4)(_IN2, _F8, _F8, _F8, numba.int64[:], numba.int64[:]),
    cache=True,
    error_model="numpy",
)
def visit_cells(ahead, x, y, cell, ix, iy):  # type: ignore[no-untyped-def]
    """``PlanarPlusController._visit_penalty``'s cells: ``floor((x + ahead) / cell)`` per
    direction into ``ix``, ``iy``; returns their box ``(x0, x1, y0, y1)``."""
    for i in range(ahead.shape[0]):
        ix[i] = math.floor((x + ahead[i, 0]) / cell)
        iy[i] = math.floor((y + ahead[i, 1]) / cell)
    x0, x1, y0, y1 = ix[0], ix[0], iy[0], iy[0]
    for i in range(ahead.shape[0]):
        x0, x1 = min(x0, ix[i]), max(x1, ix[i])
        y0, y1 = min(y0, iy[i]), max(y1, iy[i])
    return x0, x1, y0, y1


@numba.njit(
    numba.void(_IN, _IN_INT, _IN_INT, numba.int64, numba.int64, numba.int64, _F8, _F8, _VECTOR),
    cache=True,
    error_model="numpy",
)
def visit_penalty(table, ix, iy, x0, y0, width, gain, half_s, target):  # type: ignore[no-untyped-def]
    """``target = max(target - gain spent / (spent + half), 0)`` with ``spent`` read from the
    box's ``table`` at each direction's cell."""
    for i in range(target.shape[0]):
        spent = table[(ix[i] - x0) * width + iy[i] - y0]
        value = target[i] - gain * spent / (spent + half_s)
        target[i] = value if value > 0.0 else 0.0


@numba.njit(
    numba.void(_IN, _IN, _IN, numba.boolean, _F8, _F8, _F8, _F8, _VECTOR),
    cache=True,
    error_model="numpy",
)
def plus_stimulus(target, free, bare, narrow, denominator, stop, weight, level, out):  # type: ignore[no-untyped-def]
    """``PlanarPlusController._fill_stimulus``' last step for ``grade_power == 1``: the graded
    target ``target clip((L - stop) / denominator, 0, 1)``, at least ``weight`` times the bare
    robot's grade where ``narrow``, and ``level`` where the free travel (the bare robot's, if
    ``narrow``) is at most ``stop``."""
    for i in range(out.shape[0]):
        grade = (free[i] - stop) / denominator
        grade = min(max(grade, 0.0), 1.0)
        room = free[i]
        if narrow:
            bare_grade = (bare[i] - stop) / denominator
            bare_grade = weight * min(max(bare_grade, 0.0), 1.0)
            if bare_grade > grade:
                grade = bare_grade
            room = bare[i]
        out[i] = level if room <= stop else target[i] * grade


# -- the arm's kinematics: the closed forms of nfdrive.kinematics.arm, compiled as they are ---
# ``_inverse`` and ``_forward`` are written over an ``_Elementwise`` of functions: here they run
# on floats through the C library's cos, sin, atan2 and sqrt (checked against numpy's by
# :mod:`nfdrive.compiled`), one pose or configuration after the other, with the same operations
# in the same order as on numpy's arrays, so the results are those of the numpy path bit for
# bit.


#: The closed forms' ``f`` (``_Elementwise``'s names) on floats: a module, so that the kernels
#: that pass it can be cached (numba takes a module's functions as constants).
_SCALARS = types.ModuleType("nfdrive._numba_scalars")
for _name, _function in zip(
    _arm._Elementwise._fields,
    (math.cos, math.sin, math.atan2, math.sqrt, min, max),
    strict=True,
):
    setattr(_SCALARS, _name, _function)


class _Lengths(NamedTuple):
    """The lengths ``_inverse`` and ``_forward`` read of an ``ArmModel``."""

    d_bs_m: float
    d_se_m: float
    d_ew_m: float
    d_wf_m: float


_zyz_angles = numba.njit(cache=True, error_model="numpy")(_arm._zyz_angles)


@overload(_arm._zyz_angles)
def _zyz_angles_in_kernels(f, m, sign):  # type: ignore[no-untyped-def]
    """``_inverse`` calls ``_zyz_angles`` by its global name: the compiled one."""
    del f, m, sign

    def implementation(f, m, sign):  # type: ignore[no-untyped-def]
        return _zyz_angles(f, m, sign)

    return implementation


@overload(_arm._zyz)
def _zyz_in_kernels(c, s):  # type: ignore[no-untyped-def]
    """``_forward`` calls ``_zyz`` by its global name: the compiled one."""
    del c, s

    def implementation(c, s):  # type: ignore[no-untyped-def]
        return _zyz(c, s)

    return implementation


_zyz = numba.njit(cache=True, error_model="numpy")(_arm._zyz)
_inverse = numba.njit(cache=True, error_model="numpy")(_arm._inverse)
_forward = numba.njit(cache=True, error_model="numpy")(_arm._forward)


@numba.njit(
    numba.void(
        _IN,
        _IN,
        _IN,
        _IN2,
        _IN2,
        _IN,
        _IN,
        _MATRIX,
        _F8[:, :, :],
        numba.boolean[:],
        numba.boolean[:],
    ),
    cache=True,
    error_model="numpy",
)
def inverse_kinematics(  # type: ignore[no-untyped-def]
    lengths,
    base_points,
    limits,
    positions,
    rotation,
    angles,
    signs,
    joints,
    points,
    reachable,
    valid,
):
    """``nfdrive.kinematics.arm.inverse_kinematics`` of the poses ``positions[k]`` with one
    ``rotation`` and arm angles ``angles[k]`` on one branch ``signs``: the joints, the link
    points (base, shoulder, elbow, wrist, flange), the reachability and the limits' check."""
    model = _Lengths(lengths[0], lengths[1], lengths[2], lengths[3])
    r = rotation
    rows = (r[0, 0], r[0, 1], r[0, 2], r[1, 0], r[1, 1], r[1, 2], r[2, 0], r[2, 1], r[2, 2])
    branch = (signs[0], signs[1], signs[2])
    for k in range(positions.shape[0]):
        p = (positions[k, 0], positions[k, 1], positions[k, 2])
        # A module of functions and a tuple of lengths for the _Elementwise and the ArmModel.
        q, wrist, ok = _inverse(_SCALARS, model, p, rows, angles[k], branch)  # type: ignore[arg-type]
        inside = True
        for j in range(7):
            joints[k, j] = q[j]
            inside = inside and abs(q[j]) <= limits[j]
        for c in range(3):
            points[k, 0, c] = base_points[c]
            points[k, 1, c] = base_points[3 + c]
            points[k, 2, c] = wrist[c]
            points[k, 3, c] = wrist[3 + c]
            points[k, 4, c] = p[c]
        reachable[k] = ok
        valid[k] = ok and inside


@numba.njit(
    _F8(_IN, _IN, _IN, _MATRIX, _MATRIX),
    cache=True,
    error_model="numpy",
)
def forward_kinematics(lengths, base_points, joints, rotation, points):  # type: ignore[no-untyped-def]
    """``nfdrive.kinematics.arm.forward_kinematics`` of one configuration: the flange's
    rotation and the link points into ``rotation`` and ``points``; returns the arm angle."""
    model = _Lengths(lengths[0], lengths[1], lengths[2], lengths[3])
    c = (
        math.cos(joints[0]),
        math.cos(joints[1]),
        math.cos(joints[2]),
        math.cos(joints[3]),
        math.cos(joints[4]),
        math.cos(joints[5]),
        math.cos(joints[6]),
    )
    s = (
        math.sin(joints[0]),
        math.sin(joints[1]),
        math.sin(joints[2]),
        math.sin(joints[3]),
        math.sin(joints[4]),
        math.sin(joints[5]),
        math.sin(joints[6]),
    )
    rows, link, psi = _forward(_SCALARS, model, c, s)  # type: ignore[arg-type]
    for i in range(3):
        for j in range(3):
            rotation[i, j] = rows[3 * i + j]
        points[0, i] = base_points[i]
        points[1, i] = base_points[3 + i]
        points[2, i] = link[i]
        points[3, i] = link[3 + i]
        points[4, i] = link[6 + i]
    return psi


# -- the arm's link clearances: nfdrive.kinematics.geometry's distances, pair by pair ---------
# The same operations in the same order as the numpy code (its sums over the three coordinates
# run x, y, z; its clamps are np.maximum and np.minimum, which these helpers reproduce, NaN
# included), one link and obstacle at a time.

_EPS = 1e-12
_TINY = 1e-300


@numba.njit(cache=True, error_model="numpy")
def _np_maximum(a, b):  # type: ignore[no-untyped-def]
    """``np.maximum`` of two floats (NaN if either is)."""
    return a if (a >= b or a != a) else b


@numba.njit(cache=True, error_model="numpy")
def _np_minimum(a, b):  # type: ignore[no-untyped-def]
    """``np.minimum`` of two floats (NaN if either is)."""
    return a if (a <= b or a != a) else b


@numba.njit(cache=True, error_model="numpy")
def _unit(x):  # type: ignore[no-untyped-def]
    """``geometry._unit_interval``."""
    return _np_minimum(_np_maximum(x, 0.0), 1.0)


@numba.njit(cache=True, error_model="numpy")
def _point_segment(p, a, u, safe_uu):  # type: ignore[no-untyped-def]
    """``geometry._point_segment`` of one point and one segment (3-tuples)."""
    t = _unit(((p[0] - a[0]) * u[0] + (p[1] - a[1]) * u[1] + (p[2] - a[2]) * u[2]) / safe_uu)
    g0 = a[0] + t * u[0] - p[0]
    g1 = a[1] + t * u[1] - p[1]
    g2 = a[2] + t * u[2] - p[2]
    return math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)


@numba.njit(cache=True, error_model="numpy")
def _segment_segment(a1, u, uu, safe_a, a2, v, vv, safe_c):  # type: ignore[no-untyped-def]
    """``geometry._segment_segment`` of one pair: the link ``a1 + s u`` (``uu = u.u``,
    ``safe_a = max(uu, eps)``) and the capsule axis ``a2 + t v``."""
    w0, w1, w2 = a1[0] - a2[0], a1[1] - a2[1], a1[2] - a2[2]
    a, c = uu, vv
    b = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
    d = u[0] * w0 + u[1] * w1 + u[2] * w2
    e = v[0] * w0 + v[1] * w1 + v[2] * w2
    denom = a * c - b * b
    fallback = 0.0 if c > _EPS else -d / safe_a
    if denom > _EPS * _np_maximum(a * c, _EPS):
        s = _unit((b * e - c * d) / _np_maximum(denom, _EPS))
    else:
        s = _unit(fallback)
    t = (b * s + e) / safe_c
    t_clamped = _unit(t)
    if t != t_clamped:
        s = _unit((b * t_clamped - d) / safe_a)
    if not uu > _EPS:
        s = 0.0
    if not vv > _EPS:
        t_clamped = 0.0
    g0 = w0 + s * u[0] - t_clamped * v[0]
    g1 = w1 + s * u[1] - t_clamped * v[1]
    g2 = w2 + s * u[2] - t_clamped * v[2]
    return math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)


@numba.njit(cache=True, error_model="numpy")
def _segment_box(la, d, half, knots):  # type: ignore[no-untyped-def]
    """``geometry._segment_box`` of one segment ``la + t d`` in the box's frame (3-arrays);
    ``knots`` is room for 8 floats."""
    knots[:] = 0.0
    for c in range(3):
        if abs(d[c]) > _TINY:
            knots[c] = (-half[c] - la[c]) / d[c]
            knots[3 + c] = (half[c] - la[c]) / d[c]
    knots[7] = 1.0
    for i in range(8):
        knots[i] = _np_minimum(_np_maximum(knots[i], 0.0), 1.0)
    # Ascending, as numpy sorts so few: by insertion, equal values kept in their order.
    for i in range(1, 8):
        value = knots[i]
        j = i
        while j > 0 and value < knots[j - 1]:
            knots[j] = knots[j - 1]
            j -= 1
        knots[j] = value
    best = np.inf
    for i in range(7):
        lo, hi = knots[i], knots[i + 1]
        middle = 0.5 * (lo + hi)
        num = 0.0
        den = 0.0
        for c in range(3):
            work = middle * d[c] + la[c]
            gap = math.copysign(half[c], work)
            active = 1.0 if abs(work) > half[c] else 0.0
            term = ((la[c] - gap) * active) * d[c]
            square = (d[c] * d[c]) * active
            if c == 0:
                num, den = term, square
            else:
                num, den = num + term, den + square
        ratio = -num / den if den > _EPS else 0.0
        t = _np_minimum(_np_maximum(ratio, lo), hi)
        total = 0.0
        for c in range(3):
            outside = _np_maximum(abs(t * d[c] + la[c]) - half[c], 0.0)
            total = outside * outside if c == 0 else total + outside * outside
        best = total if i == 0 else _np_minimum(best, total)
    return math.sqrt(best)


@numba.njit(
    numba.void(
        numba.types.Array(_F8, 3, "A", readonly=True),
        _IN,
        _IN2,
        _IN,
        _IN2,
        _IN2,
        _IN,
        _IN,
        _IN,
        _IN2,
        _IN2,
        numba.types.Array(_F8, 3, "A", readonly=True),
        numba.boolean,
        _F8[:, :, :],
    ),
    cache=True,
    error_model="numpy",
)
def link_clearances(  # type: ignore[no-untyped-def]
    points,
    link_radii,
    sphere_centres,
    sphere_radii,
    capsule_a,
    capsule_u,
    capsule_uu,
    capsule_safe_uu,
    capsule_radii,
    box_centres,
    box_half,
    box_rt,
    axis_aligned,
    out,
):
    """``nfdrive.kinematics.geometry.link_clearances`` of configurations' link points
    ``(K, 5, 3)`` into ``out (K, 4, M)``, the obstacles in the order spheres, capsules,
    boxes (the layout's arrays, coordinates first; ``box_rt`` unused when ``axis_aligned``)."""
    spheres = sphere_radii.shape[0]
    capsules = capsule_radii.shape[0]
    la = np.empty(3)
    d = np.empty(3)
    half = np.empty(3)
    knots = np.empty(8)
    for k in range(points.shape[0]):
        for link in range(4):
            a = (points[k, link, 0], points[k, link, 1], points[k, link, 2])
            u = (
                points[k, link + 1, 0] - a[0],
                points[k, link + 1, 1] - a[1],
                points[k, link + 1, 2] - a[2],
            )
            uu = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
            safe_uu = _np_maximum(uu, _EPS)
            radius = link_radii[link]
            for m in range(spheres):
                p = (sphere_centres[0, m], sphere_centres[1, m], sphere_centres[2, m])
                core = _point_segment(p, a, u, safe_uu)
                out[k, link, m] = core - sphere_radii[m] - radius
            for m in range(capsules):
                a2 = (capsule_a[0, m], capsule_a[1, m], capsule_a[2, m])
                v = (capsule_u[0, m], capsule_u[1, m], capsule_u[2, m])
                core = _segment_segment(a, u, uu, safe_uu, a2, v, capsule_uu[m], capsule_safe_uu[m])
                out[k, link, spheres + m] = core - capsule_radii[m] - radius
            for m in range(box_centres.shape[1]):
                for c in range(3):
                    half[c] = box_half[c, m]
                if axis_aligned:
                    for c in range(3):
                        la[c] = a[c] - box_centres[c, m]
                        d[c] = u[c]
                else:
                    x0 = a[0] - box_centres[0, m]
                    x1 = a[1] - box_centres[1, m]
                    x2 = a[2] - box_centres[2, m]
                    for c in range(3):
                        la[c] = box_rt[c, 0, m] * x0 + box_rt[c, 1, m] * x1 + box_rt[c, 2, m] * x2
                        d[c] = (
                            box_rt[c, 0, m] * u[0] + box_rt[c, 1, m] * u[1] + box_rt[c, 2, m] * u[2]
                        )
                core = _segment_box(la, d, half, knots)
                out[k, link, spheres + capsules + m] = core - 0.0 - radius
