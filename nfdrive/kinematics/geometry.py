"""Links as capsules, obstacles as spheres, boxes and capsules, and the distances between them.

All distances are *clearances*: the distance between the shapes' surfaces, negative for a
sphere or capsule that penetrates a link (by how much), and ``-link radius`` at most for a box,
whose inside is not measured (a link axis inside a box counts as distance 0 to the box).

Everything is vectorised with numpy over configurations, links and obstacles at once, with the
coordinates on the *first* axis inside (``(3, ...)``): a dot product is then one multiplication
and one reduction over whole arrays, not three strided slices, and one call covers every link
and obstacle of a kind. ``tools/bench_arm.py`` times it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from nfdrive.compiled import Kernels
from nfdrive.interfaces import FloatArray, require
from nfdrive.kinematics.arm import ArmModel

_EPS = 1e-12
#: Below this a box-frame coordinate counts as not moving along a segment, m.
_TINY = 1e-300


def _empty(columns: int) -> FloatArray:
    return np.zeros((0, columns))


@dataclass(frozen=True, slots=True)
class _Layout:
    """An obstacle set's arrays as the distance functions read them: coordinates first."""

    #: ``(3, S)`` centres and ``(S,)`` radii.
    sphere_centres: FloatArray
    sphere_radii: FloatArray
    #: The capsules' axes ``(3, C)`` and ``(C,)`` radii.
    capsule_axes: _Segments
    capsule_radii: FloatArray
    #: Every obstacle's radius in the order spheres, capsules, boxes (0 for a box).
    radii: FloatArray
    #: ``(3, B)`` centres and half extents.
    box_centres: FloatArray
    box_half: FloatArray
    #: ``(3, 3, B)``, ``rt[i, j]`` the box frame's ``R_ji``; None when every box is axis-aligned.
    box_rt: FloatArray | None


@dataclass(slots=True)
class _Memo:
    """What an obstacle set derives from its arrays, once: they never change."""

    layout: _Layout | None = None
    #: :meth:`Obstacles.select` results by mask (a controller asks for the same few each tick).
    selections: dict[bytes, Obstacles] = field(default_factory=dict)


#: Distinct selections remembered per obstacle set.
_SELECTIONS = 64


@dataclass(frozen=True, slots=True)
class Obstacles:
    """Static obstacles in the arm's base frame. The arrays must not be modified."""

    #: ``(S, 4)``: centre x, y, z and radius.
    spheres: FloatArray = field(default_factory=lambda: _empty(4))
    #: ``(C, 7)``: end points a (x, y, z), b (x, y, z) and radius.
    capsules: FloatArray = field(default_factory=lambda: _empty(7))
    #: ``(B, 3)`` centres, ``(B, 3)`` half extents and ``(B, 3, 3)`` orientations (columns are
    #: the box axes in the base frame).
    box_centres: FloatArray = field(default_factory=lambda: _empty(3))
    box_half_extents: FloatArray = field(default_factory=lambda: _empty(3))
    box_rotations: FloatArray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    _memo: _Memo = field(default_factory=_Memo, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        shape = self.spheres.shape
        require(len(shape) == 2 and shape[1] == 4, "spheres", "shape (S, 4)", shape)
        shape = self.capsules.shape
        require(len(shape) == 2 and shape[1] == 7, "capsules", "shape (C, 7)", shape)
        b = self.box_centres.shape[0]
        require(
            self.box_centres.shape == (b, 3)
            and self.box_half_extents.shape == (b, 3)
            and self.box_rotations.shape == (b, 3, 3),
            "boxes",
            "centres (B, 3), half extents (B, 3), rotations (B, 3, 3)",
            (self.box_centres.shape, self.box_half_extents.shape, self.box_rotations.shape),
        )
        require(bool(np.all(self.spheres[:, 3] >= 0)), "spheres", "radii >= 0", self.spheres)
        require(bool(np.all(self.capsules[:, 6] >= 0)), "capsules", "radii >= 0", self.capsules)
        require(
            bool(np.all(self.box_half_extents >= 0)),
            "boxes",
            "half extents >= 0",
            self.box_half_extents,
        )

    @staticmethod
    def make(
        spheres: Sequence[Sequence[float]] = (),
        capsules: Sequence[Sequence[float]] = (),
        boxes: Sequence[Sequence[float]] = (),
    ) -> Obstacles:
        """From plain rows: spheres ``(x, y, z, r)``, capsules ``(ax, ay, az, bx, by, bz, r)``,
        axis-aligned boxes ``(cx, cy, cz, hx, hy, hz)`` (centre and half extents)."""
        box = np.asarray(boxes, dtype=np.float64).reshape(-1, 6)
        return Obstacles(
            spheres=np.asarray(spheres, dtype=np.float64).reshape(-1, 4),
            capsules=np.asarray(capsules, dtype=np.float64).reshape(-1, 7),
            box_centres=box[:, :3].copy(),
            box_half_extents=box[:, 3:].copy(),
            box_rotations=np.broadcast_to(np.eye(3), (box.shape[0], 3, 3)).copy(),
        )

    @staticmethod
    def from_flat(
        spheres: Sequence[float] = (), boxes: Sequence[float] = (), capsules: Sequence[float] = ()
    ) -> Obstacles:
        """From flat lists as a config holds them: spheres in groups of 4, axis-aligned boxes
        in groups of 6, capsules in groups of 7 (the rows of :meth:`make`)."""
        for name, values, size in (
            ("spheres", spheres, 4),
            ("boxes", boxes, 6),
            ("capsules", capsules, 7),
        ):
            require(len(values) % size == 0, name, f"numbers in groups of {size}", values)

        def rows(values: Sequence[float], size: int) -> list[list[float]]:
            return [list(values[i : i + size]) for i in range(0, len(values), size)]

        return Obstacles.make(
            spheres=rows(spheres, 4), capsules=rows(capsules, 7), boxes=rows(boxes, 6)
        )

    def select(self, keep: npt.NDArray[np.bool_]) -> Obstacles:
        """The obstacles where ``keep`` (one flag per obstacle, in the order spheres, capsules,
        boxes: the order of :func:`link_clearances`) is true."""
        if bool(keep.all()):
            return self
        key = keep.tobytes()
        selections = self._memo.selections
        chosen = selections.get(key)
        if chosen is None:
            s, c = self.spheres.shape[0], self.capsules.shape[0]
            boxes = keep[s + c :]
            chosen = Obstacles(
                spheres=self.spheres[keep[:s]],
                capsules=self.capsules[keep[s : s + c]],
                box_centres=self.box_centres[boxes],
                box_half_extents=self.box_half_extents[boxes],
                box_rotations=self.box_rotations[boxes],
            )
            if len(selections) >= _SELECTIONS:
                selections.clear()
            selections[key] = chosen
        return chosen

    @property
    def count(self) -> int:
        """Number of obstacles of every kind."""
        return int(self.spheres.shape[0] + self.capsules.shape[0] + self.box_centres.shape[0])

    def _layout(self) -> _Layout:
        layout = self._memo.layout
        if layout is None:
            rotations = self.box_rotations
            axis_aligned = bool(np.all(rotations == np.eye(3)))
            layout = _Layout(
                sphere_centres=np.ascontiguousarray(self.spheres[:, :3].T),
                sphere_radii=self.spheres[:, 3].copy(),
                capsule_axes=_segments(
                    np.ascontiguousarray(self.capsules[:, :3].T),
                    np.ascontiguousarray(self.capsules[:, 3:6].T),
                ),
                capsule_radii=self.capsules[:, 6].copy(),
                radii=np.concatenate(
                    [self.spheres[:, 3], self.capsules[:, 6], np.zeros(self.box_centres.shape[0])]
                ),
                box_centres=np.ascontiguousarray(self.box_centres.T),
                box_half=np.ascontiguousarray(self.box_half_extents.T),
                box_rt=None if axis_aligned else np.ascontiguousarray(rotations.transpose(2, 1, 0)),
            )
            self._memo.layout = layout
        return layout


# -- distances, coordinates first: every argument (3, ...) ------------------------------------


def _dot(x: FloatArray, y: FloatArray) -> FloatArray:
    """Dot products over the coordinate axis, ``x0 y0 + x1 y1 + x2 y2`` in that order."""
    out: FloatArray = np.add.reduce(x * y, axis=0)
    return out


def _unit_interval(x: FloatArray) -> FloatArray:
    """``x`` clamped to [0, 1] (``np.clip`` costs its Python wrapper on small arrays)."""
    out: FloatArray = np.minimum(np.maximum(x, 0.0), 1.0)
    return out


@dataclass(frozen=True, slots=True)
class _Segments:
    """Segments ``a-b`` (coordinates first) and the terms of them every distance needs."""

    a: FloatArray
    u: FloatArray
    #: ``u . u`` and ``max(u . u, eps)``.
    uu: FloatArray
    safe_uu: FloatArray
    #: ``u . u > eps`` per segment, or True when it holds for every one (the usual case).
    moving: npt.NDArray[np.bool_] | bool

    def shaped(self, pad: tuple[int, ...]) -> _Segments:
        """The same segments with ``pad`` axes appended (to broadcast against others)."""

        def pad_(x: FloatArray) -> FloatArray:
            return x.reshape(*x.shape, *pad)

        moving = self.moving
        if not isinstance(moving, bool):
            moving = moving.reshape(*moving.shape, *pad)
        return _Segments(pad_(self.a), pad_(self.u), pad_(self.uu), pad_(self.safe_uu), moving)


def _segments(a: FloatArray, b: FloatArray) -> _Segments:
    u = b - a
    uu = _dot(u, u)
    moving = uu > _EPS
    return _Segments(a, u, uu, np.maximum(uu, _EPS), True if bool(moving.all()) else moving)


def _point_segment(p: FloatArray, seg: _Segments) -> FloatArray:
    a, u = seg.a, seg.u
    t = _unit_interval(_dot(p - a, u) / seg.safe_uu)
    gap = a + t * u - p
    out: FloatArray = np.sqrt(_dot(gap, gap))
    return out


def _segment_segment(first: _Segments, second: _Segments) -> FloatArray:
    u, v = first.u, second.u
    w = first.a - second.a
    a, c = first.uu, second.uu
    b = _dot(u, v)
    d = _dot(u, w)
    e = _dot(v, w)
    denom = a * c - b * b
    safe_a, safe_c = first.safe_uu, second.safe_uu
    # Parallel segments: any s is optimal for some t, take s = 0; a point q: project p on it.
    fallback: FloatArray | float = 0.0
    if second.moving is not True:
        fallback = np.where(second.moving, 0.0, -d / safe_a)
    general = denom > _EPS * np.maximum(a * c, _EPS)
    s = _unit_interval(np.where(general, (b * e - c * d) / np.maximum(denom, _EPS), fallback))
    t = (b * s + e) / safe_c
    t_clamped = _unit_interval(t)
    s = np.where(t == t_clamped, s, _unit_interval((b * t_clamped - d) / safe_a))
    if first.moving is not True:
        s = np.where(first.moving, s, 0.0)
    if second.moving is not True:
        t_clamped = np.where(second.moving, t_clamped, 0.0)
    gap = w + s * u - t_clamped * v
    out: FloatArray = np.sqrt(_dot(gap, gap))
    return out


def _segment_box(
    seg: _Segments, centre: FloatArray, half: FloatArray, rt: FloatArray | None
) -> FloatArray:
    # In the box frame (rt applies R^T; None: the base frame's axes).
    if rt is None:
        la, d = seg.a - centre, seg.u
    else:
        la = np.add.reduce(rt * (seg.a - centre)[None], axis=1)
        d = np.add.reduce(rt * seg.u[None], axis=1)
    shape = np.broadcast(la, d, half).shape[1:]
    # Where a coordinate crosses a face plane. One that does not move crosses none: its knots
    # stay at 0, a knot anyway, as does any beyond the segment; below _TINY the quotient
    # could overflow and would only clamp to 0 or 1.
    knots = np.zeros((8, *shape))
    moving = np.abs(d) > _TINY
    np.divide(-half - la, d, out=knots[0:3], where=moving)
    np.divide(half - la, d, out=knots[3:6], where=moving)
    knots[7] = 1.0
    np.minimum(np.maximum(knots, 0.0, out=knots), 1.0, out=knots)
    knots.sort(axis=0)
    lo, hi = knots[:-1], knots[1:]  # (7, ...): the pieces
    # On a piece the active axes (the midpoint outside the slab) are fixed and the squared
    # distance is one quadratic, its nearest face on the midpoint's side. The minimum over
    # [0, 1] is the least of the pieces' minima: each piece's stationary point clamped into
    # it (where nothing moves, any point of it). One (3, 7, ...) buffer is reused throughout.
    la3, d3, h3 = la[:, None], d[:, None], half[:, None]
    work = np.multiply(0.5 * (lo + hi), d3)
    work += la3
    gap = np.copysign(h3, work)
    np.abs(work, out=work)
    active = work > h3
    np.subtract(la3, gap, out=gap)
    gap *= active
    gap *= d3
    num = np.add.reduce(gap, axis=0)
    np.multiply(d3 * d3, active, out=gap)
    den = np.add.reduce(gap, axis=0)
    ratio = np.divide(-num, den, out=np.zeros_like(num), where=den > _EPS)
    t = np.minimum(np.maximum(ratio, lo), hi)
    np.multiply(t, d3, out=work)
    work += la3
    np.abs(work, out=work)
    work -= h3
    np.maximum(work, 0.0, out=work)
    work *= work
    out: FloatArray = np.sqrt(np.add.reduce(work, axis=0).min(axis=0))
    return out


def _coordinates_first(*arrays: FloatArray) -> list[FloatArray]:
    """``(..., 3)`` arrays as ``(3, ...)`` views, their leading axes padded to broadcast."""
    given = [np.asarray(x, dtype=np.float64) for x in arrays]
    ndim = max(x.ndim for x in given)
    return [np.moveaxis(x.reshape((1,) * (ndim - x.ndim) + x.shape), -1, 0) for x in given]


def point_segment_distance(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance from points ``p`` to segments ``a-b`` (broadcast over leading axes)."""
    p3, a3, b3 = _coordinates_first(p, a, b)
    return _point_segment(p3, _segments(a3, b3))


def segment_segment_distance(
    p0: FloatArray, p1: FloatArray, q0: FloatArray, q1: FloatArray
) -> FloatArray:
    """Distance between segments ``p0-p1`` and ``q0-q1`` (broadcast over leading axes).

    The minimum of ``|p0 + s u - q0 - t v|`` over the unit square: the unconstrained optimum
    for ``s`` clamped, ``t`` from it, and ``s`` again when ``t`` had to be clamped; degenerate
    (point) segments and parallel ones fall out of the guarded divisions.
    """
    a0, a1, b0, b1 = _coordinates_first(p0, p1, q0, q1)
    return _segment_segment(_segments(a0, a1), _segments(b0, b1))


def segment_box_distance(
    a: FloatArray, b: FloatArray, centre: FloatArray, half: FloatArray, rotation: FloatArray
) -> FloatArray:
    """Distance from segments ``a-b`` ``(..., 3)`` to solid boxes (0 when they meet).

    In the box frame the squared distance of ``a + t (b - a)`` to the box is convex and
    piecewise quadratic in ``t``, with pieces bounded where a coordinate crosses a face plane
    (at most six breakpoints). Its minimum is at a breakpoint, an end, or the stationary point
    of one piece: all of them are evaluated at once, no iteration.
    """
    rot = np.asarray(rotation, dtype=np.float64)
    a3, b3, c3, h3, first_column = _coordinates_first(a, b, centre, half, rot[..., 0])
    # rt[i, j, ...] = R[..., j, i], its leading axes padded like the others'.
    lead = (1,) * (first_column.ndim - 1 - (rot.ndim - 2))
    rt = np.moveaxis(rot.reshape(lead + rot.shape), (-1, -2), (0, 1))
    return _segment_box(_segments(a3, b3), c3, h3, rt)


#: Link ``k`` runs from ``ArmPose.points_m[..., k]`` to ``points_m[..., k + 1]``.
LINK_NAMES = ("base", "upper_arm", "forearm", "hand")


def _kinds(
    a: FloatArray, b: FloatArray, obstacles: Obstacles
) -> list[tuple[FloatArray, FloatArray]]:
    """Per obstacle kind present: distances ``(K, ...)`` from segments ``a-b`` ``(3, 1, ...)``
    to each obstacle's core, and the obstacles' radii ``(K, 1, ...)`` (0 for boxes).

    The obstacles run along the axis after the coordinates, so that the configurations and
    links, the long axes, are the inner, contiguous ones of every operation.
    """
    layout = obstacles._layout()
    pad = (1,) * (a.ndim - 2)
    seg = _segments(a, b)

    def shaped(x: FloatArray) -> FloatArray:
        return x.reshape(*x.shape, *pad)

    out: list[tuple[FloatArray, FloatArray]] = []
    if layout.sphere_radii.size:
        core = _point_segment(shaped(layout.sphere_centres), seg)
        out.append((core, shaped(layout.sphere_radii)))
    if layout.capsule_radii.size:
        core = _segment_segment(seg, layout.capsule_axes.shaped(pad))
        out.append((core, shaped(layout.capsule_radii)))
    if layout.box_half.shape[-1]:
        rt = layout.box_rt
        core = _segment_box(
            seg,
            shaped(layout.box_centres),
            shaped(layout.box_half),
            None if rt is None else shaped(rt),
        )
        out.append((core, np.zeros((core.shape[0], *pad))))
    return out


def link_clearances(
    model: ArmModel, points_m: FloatArray, obstacles: Obstacles, *, kernels: Kernels | None = None
) -> FloatArray:
    """``(..., 4, M)``: clearance of every link to every obstacle (spheres, capsules, boxes).

    With ``kernels`` (:func:`nfdrive.compiled.kernels`), for one configuration ``(5, 3)`` or
    many ``(K, 5, 3)``, the same distances pair by pair, compiled, with the same result.
    """
    if obstacles.count == 0:
        return np.full((*np.shape(points_m)[:-2], len(LINK_NAMES), 0), np.inf)
    given = np.asarray(points_m, dtype=np.float64)
    ndim = given.ndim
    if kernels is not None and ndim in (2, 3) and given.shape[-2:] == (5, 3):
        return _compiled_clearances(kernels, model, given, obstacles)
    # (3, 1, ..., 5): coordinates first, then room for the obstacles' axis (a transpose, as
    # np.moveaxis is, without its argument handling).
    points = np.ascontiguousarray(given.transpose(ndim - 1, *range(ndim - 1))[:, None])
    a, b = points[..., :-1], points[..., 1:]
    kinds = _kinds(a, b, obstacles)
    if len(kinds) == 1:
        core, radius = kinds[0]
    else:
        core = np.concatenate([k[0] for k in kinds], axis=0)
        radius = obstacles._layout().radii.reshape(-1, *(1,) * (core.ndim - 1))
    per_pair = core - radius - model.capsule_radii_m
    return per_pair.transpose(*range(1, ndim), 0)


def _compiled_clearances(
    kernels: Kernels, model: ArmModel, points: FloatArray, obstacles: Obstacles
) -> FloatArray:
    """:func:`link_clearances` by the compiled kernel (see there)."""
    layout = obstacles._layout()
    configurations = points.reshape(-1, 5, 3)
    out = np.empty((configurations.shape[0], len(LINK_NAMES), obstacles.count))
    capsules = layout.capsule_axes
    kernels.link_clearances(
        configurations,
        model.capsule_radii_m,
        layout.sphere_centres,
        layout.sphere_radii,
        capsules.a,
        capsules.u,
        capsules.uu,
        capsules.safe_uu,
        layout.capsule_radii,
        layout.box_centres,
        layout.box_half,
        _NO_ROTATIONS if layout.box_rt is None else layout.box_rt,
        layout.box_rt is None,
        out,
    )
    return out[0] if points.ndim == 2 else out


#: ``box_rt`` for the kernel where every box is axis-aligned (it is not read then).
_NO_ROTATIONS = np.zeros((3, 3, 1))


def min_clearance(model: ArmModel, points_m: FloatArray, obstacles: Obstacles) -> FloatArray:
    """``(...,)``: the smallest clearance between the arm and any obstacle (inf if none)."""
    per_pair = link_clearances(model, points_m, obstacles)
    if per_pair.shape[-1] == 0:
        return np.full(per_pair.shape[:-2], np.inf)
    out: FloatArray = per_pair.min(axis=(-2, -1))
    return out


def point_clearance(point_m: FloatArray, obstacles: Obstacles) -> FloatArray:
    """``(...,)``: distance from points to the nearest obstacle surface (<= 0 inside)."""
    p = np.asarray(point_m, dtype=np.float64)
    return min_clearance_of_segments(p, p, np.zeros(()), obstacles)


def min_clearance_of_segments(
    a: FloatArray, b: FloatArray, radius_m: FloatArray, obstacles: Obstacles
) -> FloatArray:
    """``(...,)``: clearance of capsules ``a-b`` of ``radius_m`` to the nearest obstacle."""
    a3, b3 = _coordinates_first(a, b)
    best = np.full(np.broadcast_shapes(a3.shape, b3.shape)[1:], np.inf)
    for core, radius in _kinds(a3[:, None], b3[:, None], obstacles):
        best = np.minimum(best, (core - radius).min(axis=0))
    out: FloatArray = best - radius_m
    return out
