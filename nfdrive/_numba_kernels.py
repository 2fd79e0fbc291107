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
multiply-adds unless told to, and calls the C library's ``exp``, ``asin`` and ``atan2``).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from llvmlite import ir
from numba.extending import intrinsic

_F8 = numba.float64
_VECTOR = _F8[:]
_MATRIX = _F8[:, :]
#: Inputs are read-only arrays (a writable one converts): scans come read-only.
_IN = numba.types.Array(_F8, 1, "A", readonly=True)
_IN2 = numba.types.Array(_F8, 2, "A", readonly=True)
_IN_INT = numba.types.Array(numba.int64, 1, "A", readonly=True)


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
        _VECTOR,
        _IN,
        _VECTOR,
        numba.complex128[:],
        numba.types.Array(numba.complex128, 1, "A", readonly=True),
        _VECTOR,
        _F8,
        _F8,
        _F8,
        _F8,
        numba.intp,
        numba.intp,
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
):
    """``NeuralField.step`` with the sigmoid output on ``CirculantInteraction``'s gufuncs, in
    one call: :func:`sigmoid`, the forward transform (numpy's own loop at
    ``forward_loop``), the product with the kernel's spectrum as numpy's complex multiply
    computes it here (``fma(ar, br, -(ai bi))``, ``fma(ar, bi, ai br)``: checked against it
    when a field is built, ``NeuralField``), the inverse transform, :func:`euler`."""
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
        distance = math.sqrt(d2)
        half = (math.asin(widest / max(distance, widest)) + margin) * steps_per_rad
        centre = math.atan2(points[j, 1], points[j, 0]) * steps_per_rad
        lo = math.floor(centre - half)
        count = min(math.ceil(centre + half) - lo + 1, n)
        i = lo % n - 1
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
        distance = math.sqrt(d2)
        half = (math.asin(widest / max(distance, widest)) + margin) * steps_per_rad
        centre = math.atan2(points[j, 1], points[j, 0]) * steps_per_rad
        lo = math.floor(centre - half)
        count = min(math.ceil(centre + half) - lo + 1, n)
        i = lo % n - 1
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
        _IN,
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
    ranges, cos, sin, x, y, old_points, old_seen, now_ns, max_age_ns, radius, cell, per_row
):
    """``PlanarPlusController._remember``'s merge: this scan's points (``x + r cos``,
    ``y + r sin`` of its finite ranges) before the remembered ones, those too old or too far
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
            a, b, s = x + ranges[i] * cos[i], y + ranges[i] * sin[i], now_ns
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
    ``out``: exp, asin, hypot, atan2 (compared with numpy's by :mod:`nfdrive.compiled`)."""
    for i in range(x.shape[0]):
        out[0, i] = math.exp(x[i])
        out[1, i] = math.asin(y[i])
        out[2, i] = math.hypot(x[i], y[i])
        out[3, i] = math.atan2(y[i], x[i])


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
