"""An opt-in extension of the planar controller, shown by ``nfdrive bench nav`` (issue 7).

The paper's controller (``nfdrive.control.planar``, mode ``paper``) blocks every direction
whose beam hits anything nearer than the goal, all with the same ``s''``. In the BARN worlds
that blocks every forward direction from the start (the whole obstacle field lies between the
robot and the goal), so the robot turns in place or leaves the way it came. The extension keeps
the principle (one Amari field over the movement directions selects where to go; the same
kernel, readout and differential-drive mapping) and changes what the stimulus says:

* **free travel instead of a threshold** (a better configuration-space mapping): for every
  neuron's direction, how far the robot's disk (radius plus ``inflation_m``) can travel in a
  straight line before it touches an obstacle point, up to ``horizon_m`` (or the goal, if
  nearer);
* **a graded obstacle stimulus**: the target term of eq. 6 is scaled by the share of the
  horizon that is free, ``g = clip((L - stop) / (min(horizon, goal) - stop), 0, 1)``, and a
  direction with less than ``stop_distance_m`` of free travel gets ``s''`` as in eq. 7;
* **a memory of obstacle points** in the world frame (the last ``memory_s`` seconds within
  ``memory_radius_m``), so that a sensor narrower than 360 degrees still blocks what it saw
  and no longer sees; for coarse sectors, the free space of the recent scans clears the
  remembered points it covers (``carve_scans``), so that an arc of candidate points narrows
  to where the obstacle can be;
* **a memory of visited places** (``visit_gain``): the target term of a direction leading to
  where the robot has already spent time is lowered, so a peak that keeps the robot in a
  dead end fades and the field selects a way out;
* **narrow gaps** (``narrow_weight``): a gap the inflated disk does not fit through but the bare
  robot (plus ``narrow_margin_m``) does keeps a share of its stimulus instead of being a wall,
  so the field takes it when nothing better is left;
* **braking by free travel**: the forward speed never exceeds what stops the robot within the
  free travel along its heading at ``brake_decel_mps2``, nor what stops it, turning as
  commanded, before its disk touches an obstacle point on the way.

Every addition is a parameter of :class:`PlusParams`; the defaults are the ones the benchmark
supports (``docs/benchmark.md``).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from nfdrive.compiled import Kernels
from nfdrive.control.planar import (
    PlanarController,
    PlanarParams,
)
from nfdrive.interfaces import (
    FloatArray,
    PlanarObservation,
    RangeScan,
    RobotSpec,
    require,
)

IntArray = npt.NDArray[np.int64]

#: Sectors (beams with a width) are spread into rays this far apart for the obstacle memory.
SECTOR_RAY_STEP_RAD = math.radians(1.0)


@dataclass(frozen=True, slots=True)
class PlusParams:
    """What the extension adds to :class:`PlanarParams`."""

    #: Free travel beyond this counts as fully free, m.
    horizon_m: float = 2.0
    #: A direction with less free travel than this is blocked (``s''``), m.
    stop_distance_m: float = 0.05
    #: Exponent of the graded term: ``s' g**grade_power`` (1: linear in free travel).
    grade_power: float = 1.0
    #: How long obstacle points are remembered after they were last seen (0: no memory), s.
    memory_s: float = 30.0
    #: Points farther than this from the robot are forgotten, m.
    memory_radius_m: float = 4.0
    #: Grid on which remembered points are merged, m.
    memory_cell_m: float = 0.05
    #: Each memory cell's point is the running mean of the returns it got, over at most this
    #: many (0: off, the newest return only): a static surface's noise shrinks as
    #: sigma / sqrt(n). A return joins the nearest remembered mean within
    #: ``memory_restart_m`` among its own cell and the eight around it: a return that fell
    #: 2 sigma short into the cell in front of a surface is one more return of the surface,
    #: not the first of a new obstacle (cells smaller than the noise split each surface's
    #: returns, and the inner cell's mean would be that of the short tail). A return with no
    #: mean that near restarts its own cell (the world moved, or the pose did).
    memory_mean_n: int = 0
    #: See ``memory_mean_n``, m.
    memory_restart_m: float = 0.1
    #: Weight of the visited-places memory (0: off).
    visit_gain: float = 2.0
    #: Cell size of the visited-places memory, m.
    visit_cell_m: float = 0.5
    #: How far ahead a direction is looked up in the visited-places memory, m.
    visit_lookahead_m: float = 0.75
    #: Time in a cell at which its penalty is half of ``visit_gain``, s.
    visit_half_s: float = 2.0
    #: Deceleration the speed limit by free travel assumes, m/s^2 (0: off).
    brake_decel_mps2: float = 1.0
    #: Weight of gaps that only the bare robot (radius plus ``narrow_margin_m``, without the
    #: controller's ``inflation_m``) fits through: such a direction's graded term is at least
    #: this share of its bare-robot grade (0: off, gaps narrower than the inflated disk are
    #: walls).
    narrow_weight: float = 0.5
    #: The margin left in a narrow gap, m.
    narrow_margin_m: float = 0.01
    #: Coarse sectors only (scans with widths; rays are never carved): a sector reading says
    #: "free up to r over the whole arc, an obstacle somewhere on it at r", and the memory
    #: holds the arc. The free wedges of this many recent scans, taken ``carve_every_s``
    #: apart, and of the current one clear every remembered point they cover by more than
    #: ``carve_tolerance_m`` (0: off, every arc kept whole for ``memory_s``). As the robot
    #: moves and turns, the sectors' edges sweep over the obstacles and each arc shrinks to
    #: where its obstacle can be.
    carve_scans: int = 16
    #: Time between two scans of the carving history, s.
    carve_every_s: float = 0.1
    #: A point is cleared only this far inside a free wedge, m (range noise, the sector's
    #: rounding, pose drift between the scans).
    carve_tolerance_m: float = 0.05
    #: A point is cleared once this many of the scans (history and current) saw past it: one
    #: reading that claims free space it does not have (a return a filter dropped, a beam
    #: lost) cannot clear a real obstacle alone.
    carve_votes: int = 2
    #: The world may change: a sector of the current scan whose every point the history would
    #: clear by more than ``carve_change_m`` (something stepped into space seen free a moment
    #: ago; range noise moves a reading by centimetres, not that much) keeps its whole arc
    #: when the scan before saw a return within ``carve_confirm_m`` (m) of one of the arc's
    #: points (its own sector there, from its own pose). A one-scan false echo is not
    #: confirmed and is cleared; a newcomer is back after one scan.
    carve_confirm_m: float = 0.1
    #: How far in front of what the history saw free a new arc must lie to count as a change
    #: of the world, m.
    carve_change_m: float = 0.3
    #: Rays only (0: off, every remembered point kept for ``memory_s``): a remembered point in
    #: the scan's field of view is forgotten when every beam within ``clear_width_m`` of it
    #: (at its distance; at least its two nearest beams) reads more than this farther (m):
    #: the scan saw past it. With range noise, the newest point of each memory cell holds the
    #: extremes: over ``memory_s`` the cells in front of a surface collect the returns that
    #: fell 2-3 sigma short, and every gap reads that much narrower. The scan in view says
    #: where the surface is now; the memory keeps what it does not see.
    clear_tolerance_m: float = 0.0
    #: Half-width of the beams that must all see past a remembered point, m (an obstacle's
    #: edge: a beam that grazes past it must not clear it).
    clear_width_m: float = 0.02

    def __post_init__(self) -> None:
        require(self.horizon_m > 0.0, "horizon_m", "a positive distance", self.horizon_m)
        require(
            0.0 <= self.stop_distance_m < self.horizon_m,
            "stop_distance_m",
            "a distance in [0, horizon_m)",
            self.stop_distance_m,
        )
        require(self.grade_power > 0.0, "grade_power", "a positive number", self.grade_power)
        require(self.memory_s >= 0.0, "memory_s", "a time >= 0", self.memory_s)
        require(self.memory_radius_m > 0.0, "memory_radius_m", "> 0", self.memory_radius_m)
        require(self.memory_cell_m > 0.0, "memory_cell_m", "> 0", self.memory_cell_m)
        require(
            0 <= self.memory_mean_n <= 10_000, "memory_mean_n", "in [0, 10000]", self.memory_mean_n
        )
        restart = self.memory_restart_m
        require(0.0 < restart < math.inf, "memory_restart_m", "a finite number > 0", restart)
        require(self.visit_gain >= 0.0, "visit_gain", "a number >= 0", self.visit_gain)
        require(self.visit_cell_m > 0.0, "visit_cell_m", "> 0", self.visit_cell_m)
        require(self.visit_lookahead_m >= 0.0, "visit_lookahead_m", ">= 0", self.visit_lookahead_m)
        require(self.visit_half_s > 0.0, "visit_half_s", "> 0", self.visit_half_s)
        require(self.brake_decel_mps2 >= 0.0, "brake_decel_mps2", ">= 0", self.brake_decel_mps2)
        weight = self.narrow_weight
        require(0.0 <= weight <= 1.0, "narrow_weight", "a share in [0, 1]", weight)
        require(self.narrow_margin_m >= 0.0, "narrow_margin_m", ">= 0", self.narrow_margin_m)
        require(0 <= self.carve_scans <= 100, "carve_scans", "in [0, 100]", self.carve_scans)
        require(self.carve_every_s >= 0.0, "carve_every_s", ">= 0", self.carve_every_s)
        require(
            0.0 <= self.carve_tolerance_m < math.inf,
            "carve_tolerance_m",
            "a finite number >= 0",
            self.carve_tolerance_m,
        )
        require(1 <= self.carve_votes <= 101, "carve_votes", "in [1, 101]", self.carve_votes)
        for name in ("carve_confirm_m", "carve_change_m", "clear_tolerance_m", "clear_width_m"):
            value = getattr(self, name)
            require(0.0 <= value < math.inf, name, "a finite number >= 0", value)


def free_travel(
    directions: FloatArray,
    points: FloatArray,
    radius_m: float,
    horizon_m: float,
) -> FloatArray:
    """Per direction of a uniform circle (``directions`` is ``circle_codebook(n)``), how far a
    disk of ``radius_m`` at the origin travels before it touches one of ``points`` (``(k, 2)``,
    relative to the disk's centre), capped at ``horizon_m``. A point already inside the disk
    stops every direction that approaches it. :func:`free_travels` for several radii at once."""
    return free_travels(directions, points, (radius_m,), horizon_m)[0]


#: A point's interval of directions is widened by this on either side, rad: far more than the
#: rounding of its angle and half-width (a few 1e-16 rad), so that every direction the exact
#: test below counts as hit lies inside it (the test then decides, as before).
_MARGIN = 1e-6


def free_travels(
    directions: FloatArray,
    points: FloatArray,
    radii_m: tuple[float, ...],
    horizon_m: float,
    work: FloatArray | None = None,
    *,
    kernels: Kernels | None = None,
    fused: bool = False,
) -> list[FloatArray]:
    """:func:`free_travel` for each of ``radii_m``, sharing the work.

    A disk of radius ``r`` moving along ``u`` touches a point ``p`` at ``d = |p|`` when
    ``u . p > 0`` and ``d^2 - (u . p)^2 < r^2``, after ``u . p - sqrt(r^2 - d^2 + (u . p)^2)``.
    Only directions within ``asin(r / d)`` of the point's (all of the half circle facing it for
    ``d <= r``) can pass the test, so each point is tested against the directions of that
    interval alone (a tenth of ``n`` on average in the BARN worlds), not all of them: an angular
    index instead of the ``(n, k)`` test of every pair. The dot products are still the one
    matrix product of every direction with every point (``work``, if big enough, holds it):
    BLAS computes them with fused multiply-adds, and a gathered product would differ from it
    in the last bit; the test and the travel are the same operations on the same numbers, and
    the minimum over a point set does not depend on the order: the same result bit for bit.
    """
    n = directions.shape[0]
    outs = [np.full(n, horizon_m) for _ in radii_m]
    if points.shape[0] == 0:
        return outs
    dist2 = np.einsum("ij,ij->i", points, points)
    widest = max(radii_m)
    bound = (horizon_m + widest) ** 2
    if kernels is not None and fused:  # the products where needed, compiled
        travels = _travels_array(radii_m, n, horizon_m)
        radii, bounds = _radii_bounds(radii_m, horizon_m)
        kernels.free_travel_fused(
            directions, points, dist2, radii, bounds, bound, widest, _MARGIN, travels
        )
        return list(travels)
    near = dist2 < bound
    pts = points[near]
    k = pts.shape[0]
    if k == 0:
        return outs
    d2 = dist2[near]
    if work is not None and work.shape[0] >= n * k:
        along_all = np.matmul(directions, pts.T, out=work[: n * k].reshape(n, k))
    else:
        along_all = directions @ pts.T
    if kernels is not None:  # the same test, compiled
        travels = _travels_array(radii_m, n, horizon_m)
        kernels.free_travel(
            along_all, pts, d2, *_radii_bounds(radii_m, horizon_m), widest, _MARGIN, travels
        )
        return list(travels)
    # Each point's interval of directions, in units of the codebook's step.
    steps_per_rad = n / (2.0 * math.pi)
    half = np.sqrt(d2)
    np.maximum(half, widest, out=half)
    np.divide(widest, half, out=half)
    np.arcsin(half, out=half)
    half += _MARGIN
    half *= steps_per_rad
    centre = np.arctan2(pts[:, 1], pts[:, 0])
    centre *= steps_per_rad
    lo = np.floor(centre - half).astype(np.int64)
    count = np.ceil(centre + half).astype(np.int64)
    count -= lo - 1
    np.minimum(count, n, out=count)
    # Every pair (direction, point) of those intervals, point by point: the direction's index
    # ``(lo + j) mod n`` and the pair's place in the row-major product.
    starts = np.cumsum(count)
    starts -= count
    index = np.arange(int(starts[-1] + count[-1]))
    index += np.repeat(lo - starts, count)
    index %= n
    point = np.repeat(np.arange(k), count)
    flat = index * k
    flat += point
    along = along_all.reshape(-1).take(flat)
    perp2 = d2.take(point)
    perp2 -= along * along
    ahead = along > 0.0
    for radius, out in zip(radii_m, outs, strict=True):
        lateral = radius * radius - perp2
        hit = lateral > 0.0
        hit &= ahead
        if radius != widest:  # the points farther than before for this radius
            hit &= (d2 < (horizon_m + radius) ** 2).take(point)
        # lateral > 0 where hit: the root as before, without the clamp at 0 it needed there.
        travel = np.sqrt(lateral[hit])
        np.subtract(along[hit], travel, out=travel)
        nearest = np.full(n, np.inf)
        np.minimum.at(nearest, index[hit], travel)
        np.maximum(nearest, 0.0, out=nearest)
        np.minimum(out, nearest, out=out)
    return outs


#: :func:`first_per_cell` marks the cells' bounding box in a table when it has at most this
#: many cells per row (a BARN memory: at most 160 x 160), else it sorts.
_CELL_TABLE_PER_ROW = 64


def _travels_array(radii_m: tuple[float, ...], n: int, horizon_m: float) -> FloatArray:
    return np.full((len(radii_m), n), horizon_m)


def _radii_bounds(radii_m: tuple[float, ...], horizon_m: float) -> tuple[FloatArray, FloatArray]:
    """The radii, and the squared distance within which a point counts for each (as above)."""
    bounds = [(horizon_m + radius) ** 2 for radius in radii_m]
    return np.array(radii_m, dtype=np.float64), np.array(bounds)


def fused_products_match(directions: FloatArray, kernels: Kernels | None) -> bool:
    """Whether the compiled dot products (``fma_products`` of :mod:`nfdrive._numba_kernels`)
    are this machine's BLAS product ``directions @ points.T`` bit for bit, checked on random
    point sets of every size up to 33 and some larger ones (a single point is a matrix-vector
    product, summed the other way round). Only then does :func:`free_travels` compute the
    products where it needs them (``fused=True``)."""
    if kernels is None:
        return False
    rng = np.random.default_rng(0)
    for k in (*range(1, 34), 64, 173, 500, 2049):
        points = rng.normal(0.0, 2.0, (k, 2))
        if not np.array_equal(directions @ points.T, kernels.fma_products(directions, points)):
            return False
    return True


def first_per_cell(cells: IntArray) -> IntArray:
    """The index of the first row of each distinct row of ``cells`` (``(m, 2)`` integers), in
    the rows' lexicographic order: ``np.unique(cells, axis=0, return_index=True)[1]``.

    The two columns become one key that sorts the same way (the row's offset in the bounding
    box of the cells, row-major). Where the box is small against the rows, each key's first row
    is the minimum row index written into a table of the box, read back in key order; else a
    stable sort keeps each key's first row. Either way the same result as ``np.unique``,
    without its structured-array sort.
    """
    m = cells.shape[0]
    if m == 0:
        return np.zeros(0, dtype=np.int64)
    ix, iy = cells[:, 0], cells[:, 1]
    x0, y0 = int(ix.min()), int(iy.min())  # (a column's reduction: axis=0 is slower)
    width = int(iy.max()) - y0 + 1
    size = float(int(ix.max()) - x0 + 1) * width
    if size >= 2.0**62:  # a key would overflow: the general way
        first: IntArray = np.unique(cells, axis=0, return_index=True)[1]
        return first
    key = ix - x0
    key *= width
    key += iy
    key -= y0
    if size <= _CELL_TABLE_PER_ROW * m:
        table = np.full(int(size), m, dtype=np.int64)
        np.minimum.at(table, key, np.arange(m))
        kept: IntArray = table[table < m]
        return kept
    order = np.argsort(key, kind="stable")
    ordered = key[order]
    new = np.empty(m, dtype=np.bool_)
    new[0] = True
    np.not_equal(ordered[1:], ordered[:-1], out=new[1:])
    sorted_first: IntArray = order[new]
    return sorted_first


def _rays(scan: RangeScan) -> bool:
    """Whether ``scan`` is of rays (no reading has a width)."""
    return scan.widths_rad is None or not np.any(scan.widths_rad > 0.0)


def _cell_codes(cells: IntArray) -> IntArray:
    """One integer per cell ``(ix, iy)`` (for cells within 2**31 of the origin)."""
    codes: IntArray = cells[:, 0] * (1 << 32) + (cells[:, 1] + (1 << 31))
    return codes


def _range_minimum(values: FloatArray, lo: IntArray, hi: IntArray) -> FloatArray:
    """``min(values[lo[i]:hi[i]])`` for every ``i`` (each range non-empty): a sparse table of
    minima over windows of powers of two, two lookups a range."""
    tables = [values]
    width = 1
    while 2 * width <= values.size:
        last = tables[-1]
        tables.append(np.minimum(last[:-width], last[width:]))
        width *= 2
    length = hi - lo
    level = np.floor(np.log2(length)).astype(np.int64)
    out = np.empty(lo.size)
    for k in np.unique(level).tolist():
        at = level == k
        table, span = tables[k], 1 << k
        out[at] = np.minimum(table[lo[at]], table[hi[at] - span])
    return out


#: A point this close to a sector edge is taken as on it, rad (far above rounding, far below a
#: beam's spacing).
_EDGE_RAD = 1e-6


@dataclass(frozen=True, slots=True)
class FreeWedges:
    """The free space one scan of sectors saw: from the pose ``(x_m, y_m, yaw_rad)`` each
    sector's arc ``[lo, hi)`` (relative to the heading, ``lo`` increasing from ``lo[0]``, the
    arcs not overlapping) is free up to ``reach_m``: its range, the sensor's maximum where it
    saw nothing (``inf``), nothing where its reading is unknown (``nan``, a return a filter
    dropped)."""

    x_m: float
    y_m: float
    yaw_rad: float
    lo_rad: FloatArray
    hi_rad: FloatArray
    reach_m: FloatArray
    #: The sectors' readings, in the same order.
    ranges_m: FloatArray

    @classmethod
    def of_scan(cls, scan: RangeScan, x_m: float, y_m: float, yaw_rad: float) -> FreeWedges:
        """The wedges of ``scan`` (which must have widths) seen from the pose."""
        assert scan.widths_rad is not None
        order = np.argsort(scan.angles_rad, kind="stable")
        half = 0.5 * scan.widths_rad[order]
        centre = scan.angles_rad[order]
        ranges = scan.ranges_m[order]
        reach = np.where(np.isfinite(ranges), ranges, scan.range_max_m)
        reach[np.isnan(ranges)] = 0.0
        return cls(x_m, y_m, yaw_rad, centre - half, centre + half, reach, ranges)

    def _bearings(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Each point's bearing from the pose relative to the heading (in ``[lo[0], lo[0] +
        2 pi)``) and its distance."""
        dx, dy = points[:, 0] - self.x_m, points[:, 1] - self.y_m
        bearing = np.arctan2(dy, dx) - self.yaw_rad
        first = float(self.lo_rad[0])
        bearing -= first
        np.mod(bearing, 2.0 * math.pi, out=bearing)
        bearing += first
        return bearing, np.hypot(dx, dy)

    def sectors_of(self, points: FloatArray) -> IntArray:
        """The index of the sector whose arc holds each point (-1 outside every arc)."""
        bearing, _ = self._bearings(points)
        sector = np.searchsorted(self.lo_rad, bearing, side="right") - 1
        np.clip(sector, 0, self.lo_rad.size - 1, out=sector)
        inside = (bearing >= self.lo_rad[sector]) & (bearing < self.hi_rad[sector])
        found: IntArray = np.where(inside, sector, -1)
        return found

    def sees_at(self, points: FloatArray, tolerance_m: float) -> npt.NDArray[np.bool_]:
        """Which of ``points`` this scan saw a return at: within ``tolerance_m`` of the range
        of the sector whose arc holds it (from this scan's own pose, so a turn or a step
        between two scans does not matter)."""
        sector = self.sectors_of(points)
        _, distance = self._bearings(points)
        ranges = self.ranges_m[np.maximum(sector, 0)]
        with np.errstate(invalid="ignore"):  # inf - inf, nan
            seen: npt.NDArray[np.bool_] = (sector >= 0) & (np.abs(ranges - distance) <= tolerance_m)
        return seen

    def covers(self, points: FloatArray, tolerance_m: float) -> npt.NDArray[np.bool_]:
        """Which of ``points`` (world frame, ``(k, 2)``) lie within a sector's arc more than
        ``tolerance_m`` nearer than its reach: space the scan saw free."""
        bearing, distance = self._bearings(points)
        # A point on an edge (the arc's own ends, spread from this very scan) belongs to both
        # sectors, whichever side its rounding puts it: free only as far as both saw free.
        reach = np.full(bearing.size, math.inf)
        for side in (-_EDGE_RAD, _EDGE_RAD):
            shifted = bearing + side
            sector = np.searchsorted(self.lo_rad, shifted, side="right") - 1
            np.clip(sector, 0, self.lo_rad.size - 1, out=sector)
            seen = (shifted >= self.lo_rad[sector]) & (shifted < self.hi_rad[sector])
            np.minimum(reach, np.where(seen, self.reach_m[sector], 0.0), out=reach)
        covered: npt.NDArray[np.bool_] = distance < reach - tolerance_m
        return covered


class PlanarPlusController(PlanarController):
    """The planar controller with the extensions of :class:`PlusParams` (mode ``plus``).

    ``params`` (the paper's parameters: field, gains, limits) keep their meaning; ``plus``
    holds the additions. Plugs into :class:`~nfdrive.runtime.service.Service` in place of its
    ``controller`` (see ``nfdrive.navbench``).
    """

    def __init__(
        self, params: PlanarParams, robot: RobotSpec, plus: PlusParams | None = None
    ) -> None:
        super().__init__(params, robot)
        self.plus = plus if plus is not None else PlusParams()
        self._points = np.zeros((0, 2))
        self._seen_ns = np.zeros(0, dtype=np.int64)
        #: With ``memory_mean_n``: each point's cell and how many returns its mean holds.
        self._cells = np.zeros((0, 2), dtype=np.int64)
        self._counts = np.zeros(0)
        self._visits: dict[tuple[int, int], float] = {}
        self.free_m = np.full(params.neurons, self.plus.horizon_m)
        self._brake_free = self.free_m
        #: This tick's obstacle points relative to the robot, for the braking path's check.
        self._relative = np.zeros((0, 2))
        # Where each direction's visit lookup lands, relative to the robot (the same numbers
        # every tick), and the room for the free travel's dot products.
        self._ahead = self.codebook * self.plus.visit_lookahead_m
        self._visit_ix = np.empty(params.neurons, dtype=np.int64)
        self._visit_iy = np.empty(params.neurons, dtype=np.int64)
        self._fused = fused_products_match(self.codebook, self.kernels)
        self._work = np.empty(0)
        #: The free space of recent sector scans (``carve_scans``), oldest first, and when the
        #: newest of them was taken.
        self._wedges: collections.deque[FreeWedges] = collections.deque(
            maxlen=max(1, self.plus.carve_scans)
        )
        self._wedge_ns: int | None = None
        #: The previous tick's sector scan, for :attr:`PlusParams.carve_confirm_m`.
        self._last_wedges: FreeWedges | None = None

    def use_kernels(self, kernels: Kernels | None) -> None:
        """As the paper controller's, and the free travel's products checked again."""
        super().use_kernels(kernels)
        self._fused = fused_products_match(self.codebook, kernels)

    def reset(self) -> None:
        """Forget the peak, the last command and both memories."""
        super().reset()
        self._points = np.zeros((0, 2))
        self._seen_ns = np.zeros(0, dtype=np.int64)
        self._cells = np.zeros((0, 2), dtype=np.int64)
        self._counts = np.zeros(0)
        self._visits.clear()
        self._wedges.clear()
        self._wedge_ns = None
        self._last_wedges = None

    def _remember(self, observation: PlanarObservation, now_ns: int) -> FloatArray:
        """World-frame obstacle points: this scan's hits merged with the remembered ones, and
        for sectors without what recent scans saw free (:meth:`_carve`)."""
        points = self._merge(observation, now_ns)
        scan = observation.scan
        if self.plus.carve_scans > 0 and scan.widths_rad is not None and scan.widths_rad.size:
            points = self._carve(observation, points, now_ns)
        elif self.plus.clear_tolerance_m > 0.0 and self.plus.memory_s > 0.0 and _rays(scan):
            points = self._clear_seen_past(observation, now_ns)
        return points

    def _clear_seen_past(self, observation: PlanarObservation, now_ns: int) -> FloatArray:
        """The memory without the remembered points this scan of rays saw past
        (:attr:`PlusParams.clear_tolerance_m`): every beam within ``clear_width_m`` of such a
        point (at least the two beams beside its bearing) reads more than the tolerance
        beyond it. A beam without a return (``inf``) saw free space to the sensor's range; an
        unknown reading (``nan``) saw nothing, and keeps every point behind it."""
        q, pose, scan = self.plus, observation.pose, observation.scan
        old = np.flatnonzero(self._seen_ns != now_ns)
        if old.size == 0 or scan.angles_rad.size < 2:
            return self._points
        order = np.argsort(scan.angles_rad, kind="stable")
        angles = scan.angles_rad[order]
        reach = np.where(np.isnan(scan.ranges_m), 0.0, scan.ranges_m)[order]
        np.minimum(reach, scan.range_max_m, out=reach)
        points = self._points[old]
        dx, dy = points[:, 0] - pose.x_m, points[:, 1] - pose.y_m
        distance = np.hypot(dx, dy)
        bearing = np.arctan2(dy, dx) - pose.yaw_rad
        # Relative to the first beam, in [0, 2 pi): outside the field of view past the last.
        bearing = np.mod(bearing - angles[0], 2.0 * math.pi) + angles[0]
        inside = bearing <= angles[-1]
        step = float(np.max(np.diff(angles)))
        half = np.arctan2(q.clear_width_m, np.maximum(distance, 1e-9))
        lo = np.searchsorted(angles, bearing - np.maximum(half, step), side="left")
        hi = np.searchsorted(angles, bearing + np.maximum(half, step), side="right")
        np.clip(lo, 0, angles.size - 1, out=lo)
        np.clip(hi, lo + 1, angles.size, out=hi)
        nearest = _range_minimum(reach, lo, hi)
        gone = inside & (nearest > distance + q.clear_tolerance_m)
        if not np.any(gone):
            return self._points
        keep = np.ones(self._points.shape[0], dtype=np.bool_)
        keep[old[gone]] = False
        self._keep(keep)
        return self._points

    def _keep(self, keep: npt.NDArray[np.bool_]) -> None:
        """Only the remembered points ``keep`` marks (with their cells and counts)."""
        self._points, self._seen_ns = self._points[keep], self._seen_ns[keep]
        if self.plus.memory_mean_n > 0:
            self._cells, self._counts = self._cells[keep], self._counts[keep]

    def _carve(self, observation: PlanarObservation, points: FloatArray, now_ns: int) -> FloatArray:
        """``points`` without those that ``carve_votes`` of the recent scans' free wedges and
        this one's cover.

        The world is taken as static over the history (``carve_scans`` times
        ``carve_every_s``): what a sector saw free a second ago is free now. A real obstacle's
        points are never covered by a scan that sees it (its sector's range is at most their
        distance); the rest of an arc, in front of the obstacle or beside it, is covered as
        soon as sectors from other poses or headings see past it. Where the world did change
        (every point of a sector's new arc far inside the history's free space), a reading the
        scan before confirms keeps its arc (:meth:`_keep_confirmed`)."""
        q, pose = self.plus, observation.pose
        current = FreeWedges.of_scan(observation.scan, pose.x_m, pose.y_m, pose.yaw_rad)
        if points.shape[0]:
            votes = current.covers(points, q.carve_tolerance_m).astype(np.int64)
            for wedges in self._wedges:
                votes += wedges.covers(points, q.carve_tolerance_m)
            free = votes >= q.carve_votes
            if np.any(free):
                self._keep_confirmed(current, points, free, now_ns)
                keep = ~free
                points = points[keep]
                if q.memory_s > 0.0:
                    self._keep(keep)
        if self._wedge_ns is None or now_ns - self._wedge_ns >= q.carve_every_s * 1e9:
            self._wedges.append(current)
            self._wedge_ns = now_ns
        self._last_wedges = current
        return points

    def _keep_confirmed(
        self, current: FreeWedges, points: FloatArray, free: npt.NDArray[np.bool_], now_ns: int
    ) -> None:
        """Unmark (in ``free``) this scan's points of every sector whose whole new arc the
        history marks by more than ``carve_change_m``, when the scan before saw a return at one
        of the arc's points: a sector's reading says an obstacle is somewhere on its arc, and
        history that rules out all of the arc by that much means the world changed there
        (someone stepped in), not that nothing is there."""
        q = self.plus
        fresh = self._seen_ns == now_ns if q.memory_s > 0.0 else np.ones(free.size, bool)
        sector = current.sectors_of(points)
        fresh &= sector >= 0
        if not np.any(fresh & free):
            return
        # Marked by as many scans with the change's margin: far in front of what they saw.
        changed = np.zeros(free.size, dtype=np.bool_)
        candidates = np.flatnonzero(fresh & free)
        votes = np.zeros(candidates.size, dtype=np.int64)
        tolerance = q.carve_tolerance_m + q.carve_change_m
        for wedges in self._wedges:
            votes += wedges.covers(points[candidates], tolerance)
        changed[candidates] = votes >= q.carve_votes
        count = current.lo_rad.size
        total = np.bincount(sector[fresh], minlength=count)
        moved = np.bincount(sector[fresh & changed], minlength=count)
        emptied = (total > 0) & (moved == total)
        if not np.any(emptied) or self._last_wedges is None:
            return
        # Confirmed: the scan before saw a return where one of the sector's new points lies.
        seen = np.zeros(free.size, dtype=np.bool_)
        seen[candidates] = self._last_wedges.sees_at(points[candidates], q.carve_confirm_m)
        emptied &= np.bincount(sector[fresh & seen], minlength=count) > 0
        if np.any(emptied):
            free &= ~(fresh & emptied[np.maximum(sector, 0)])

    def _merge(self, observation: PlanarObservation, now_ns: int) -> FloatArray:
        """This scan's hits merged with the remembered points (the memory itself)."""
        q = self.plus
        pose = observation.pose
        # A sector of a coarse sensor stands for the arc of points it may hold.
        scan_angles, scan_ranges = observation.scan.rays(SECTOR_RAY_STEP_RAD)
        if q.memory_s > 0.0 and q.memory_mean_n > 0:
            return self._merge_mean(observation, now_ns, scan_angles, scan_ranges)
        if q.memory_s > 0.0 and self.kernels is not None:  # the same merge, compiled
            merged, points, seen = self.kernels.remember(  # the misses skipped there
                scan_ranges,
                scan_angles,
                pose.yaw_rad,
                pose.x_m,
                pose.y_m,
                self._points,
                self._seen_ns,
                now_ns,
                q.memory_s * 1e9,
                q.memory_radius_m,
                q.memory_cell_m,
                _CELL_TABLE_PER_ROW,
            )
            if merged:
                self._points, self._seen_ns = points, seen
                return self._points
        hit = np.isfinite(scan_ranges)
        angles = scan_angles[hit] + pose.yaw_rad
        ranges = scan_ranges[hit]
        cos, sin = np.cos(angles), np.sin(angles)
        fresh = np.stack([pose.x_m + ranges * cos, pose.y_m + ranges * sin], axis=1)
        if q.memory_s <= 0.0:
            return fresh
        points = np.vstack([fresh, self._points])
        seen = np.concatenate([np.full(len(fresh), now_ns, dtype=np.int64), self._seen_ns])
        keep = (now_ns - seen <= q.memory_s * 1e9) & (
            np.hypot(points[:, 0] - pose.x_m, points[:, 1] - pose.y_m) <= q.memory_radius_m
        )
        points, seen = points[keep], seen[keep]
        # One point per grid cell, the newest (fresh points come first, np.unique keeps the
        # first occurrence).
        first = first_per_cell(np.floor(points / q.memory_cell_m).astype(np.int64))
        self._points, self._seen_ns = points[first], seen[first]
        return self._points

    def _merge_mean(
        self, observation: PlanarObservation, now_ns: int, angles: FloatArray, ranges: FloatArray
    ) -> FloatArray:
        """:meth:`_merge` with each cell's point the running mean of its returns
        (:attr:`PlusParams.memory_mean_n`)."""
        q, pose = self.plus, observation.pose
        hit = np.isfinite(ranges)
        bearing = angles[hit] + pose.yaw_rad
        fresh = np.stack(
            [pose.x_m + ranges[hit] * np.cos(bearing), pose.y_m + ranges[hit] * np.sin(bearing)], 1
        )
        keep = (now_ns - self._seen_ns <= q.memory_s * 1e9) & (
            np.hypot(self._points[:, 0] - pose.x_m, self._points[:, 1] - pose.y_m)
            <= q.memory_radius_m
        )
        self._keep(keep)
        # This scan's returns, one mean per cell, then each cell's old mean (one per cell).
        cells = np.floor(fresh / q.memory_cell_m).astype(np.int64)
        if self._cells.shape[0] and cells.shape[0]:
            cells = self._join(fresh, cells)
        keys, inverse, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
        inverse = inverse.reshape(-1)
        sums = np.zeros((keys.shape[0], 2))
        np.add.at(sums, inverse, fresh)
        means = sums / counts[:, None]
        every, where = np.unique(np.vstack([keys, self._cells]), axis=0, return_inverse=True)
        where = where.reshape(-1)
        new_at, old_at = where[: keys.shape[0]], where[keys.shape[0] :]
        points = np.full((every.shape[0], 2), np.nan)
        total = np.zeros(every.shape[0])
        seen = np.zeros(every.shape[0], dtype=np.int64)
        points[old_at], total[old_at], seen[old_at] = self._points, self._counts, self._seen_ns
        before, n_before = points[new_at], total[new_at]
        same = np.isfinite(before[:, 0]) & (
            np.hypot(*(means - np.nan_to_num(before)).T) <= q.memory_restart_m
        )
        n_before = np.where(same, n_before, 0.0)
        n_after = n_before + counts
        weight = counts / np.minimum(n_after, q.memory_mean_n)
        np.minimum(weight, 1.0, out=weight)
        merged = np.where(
            same[:, None], before + (means - np.nan_to_num(before)) * weight[:, None], means
        )
        points[new_at] = merged
        total[new_at] = np.minimum(n_after, q.memory_mean_n)
        seen[new_at] = now_ns
        self._points, self._seen_ns, self._cells, self._counts = points, seen, every, total
        return self._points

    def _join(self, fresh: FloatArray, cells: IntArray) -> IntArray:
        """The cell each of the ``fresh`` returns joins (:attr:`PlusParams.memory_mean_n`): of
        its own cell and the eight around it, the one whose remembered mean lies nearest to
        it, within ``memory_restart_m``; its own cell where none does."""
        q = self.plus
        codes = _cell_codes(self._cells)
        order = np.argsort(codes)
        ordered = codes[order]
        best = np.full(fresh.shape[0], q.memory_restart_m)
        chosen = cells.copy()
        for da in (-1, 0, 1):
            for db in (-1, 0, 1):
                candidate = cells + np.array([da, db])
                code = _cell_codes(candidate)
                at = np.minimum(np.searchsorted(ordered, code), ordered.size - 1)
                found = ordered[at] == code
                gap = np.hypot(*(self._points[order[at]] - fresh).T)
                nearer = found & (gap <= best)
                best = np.where(nearer, gap, best)
                chosen[nearer] = candidate[nearer]
        return chosen

    def _visit_penalty(self, x_m: float, y_m: float, period_s: float) -> FloatArray | None:
        q = self.plus
        if q.visit_gain <= 0.0:
            return None
        here = (math.floor(x_m / q.visit_cell_m), math.floor(y_m / q.visit_cell_m))
        self._visits[here] = self._visits.get(here, 0.0) + period_s
        ix = np.floor((x_m + self._ahead[:, 0]) / q.visit_cell_m).astype(np.int64)
        iy = np.floor((y_m + self._ahead[:, 1]) / q.visit_cell_m).astype(np.int64)
        spent = self._time_spent(ix, iy)
        penalty: FloatArray = q.visit_gain * spent / (spent + q.visit_half_s)
        return penalty

    def _visit_penalty_compiled(self, x_m: float, y_m: float, period_s: float) -> None:
        """:meth:`_visit_penalty` and its use on the target, on the compiled kernels: the
        cells and their box in one pass, the table of the box from the memory, the penalty in
        one more."""
        q, kernels = self.plus, self.kernels
        assert kernels is not None
        here = (math.floor(x_m / q.visit_cell_m), math.floor(y_m / q.visit_cell_m))
        self._visits[here] = self._visits.get(here, 0.0) + period_s
        ix, iy = self._visit_ix, self._visit_iy
        x0, x1, y0, y1 = kernels.visit_cells(self._ahead, x_m, y_m, q.visit_cell_m, ix, iy)
        height, width = x1 - x0 + 1, y1 - y0 + 1
        if height * width > ix.shape[0]:  # a look-ahead of many cells: as before
            spent = self._time_spent(ix, iy)
            penalty = q.visit_gain * spent / (spent + q.visit_half_s)
            np.maximum(self._target - penalty, 0.0, out=self._target)
            return
        table = self._spent_table(x0, y0, height, width)
        kernels.visit_penalty(
            table, ix, iy, x0, y0, width, q.visit_gain, q.visit_half_s, self._target
        )

    def _spent_table(self, x0: int, y0: int, height: int, width: int) -> FloatArray:
        """The time spent in each cell of the box from ``(x0, y0)``, row-major: read once per
        cell of the box, or per visited cell if fewer."""
        visits = self._visits
        table = np.zeros(height * width)
        if len(visits) < height * width:
            for (a, b), spent_s in visits.items():
                if 0 <= a - x0 < height and 0 <= b - y0 < width:
                    table[(a - x0) * width + b - y0] = spent_s
        else:
            for a in range(height):
                for b in range(width):
                    table[a * width + b] = visits.get((x0 + a, y0 + b), 0.0)
        return table

    def _time_spent(self, ix: IntArray, iy: IntArray) -> FloatArray:
        """The time spent in each cell ``(ix[i], iy[i])``: the directions' cells lie in a small
        box around the robot (a few cells for the default look-ahead), so the memory is read
        once per cell of the box (or per visited cell, if fewer) into a table, not once per
        direction."""
        x0, y0 = int(ix.min()), int(iy.min())
        height, width = int(ix.max()) - x0 + 1, int(iy.max()) - y0 + 1
        visits = self._visits
        if height * width > ix.shape[0]:  # a look-ahead of many cells: a lookup per direction
            pairs = zip(ix.tolist(), iy.tolist(), strict=True)
            return np.array([visits.get(cell, 0.0) for cell in pairs])
        table = self._spent_table(x0, y0, height, width)
        key = (ix - x0) * width
        key += iy
        key -= y0
        return table.take(key)

    def _fill_stimulus(
        self, observation: PlanarObservation, distance_m: float, now_ns: int, period_s: float
    ) -> None:
        """The graded stimulus from the free travel, with both memories."""
        p, q = self.params, self.plus
        pose = observation.pose
        distance = distance_m
        if self.kernels is not None and q.visit_gain > 0.0:  # the same penalty, compiled
            self._visit_penalty_compiled(pose.x_m, pose.y_m, period_s)
        else:
            penalty = self._visit_penalty(pose.x_m, pose.y_m, period_s)
            if penalty is not None:
                np.maximum(self._target - penalty, 0.0, out=self._target)
        points = self._remember(observation, now_ns)
        relative = points - np.array([pose.x_m, pose.y_m])
        self._relative = relative
        radius = self.robot.radius_m + p.inflation_m
        narrow = q.narrow_weight > 0.0
        radii = (radius, self.robot.radius_m + q.narrow_margin_m) if narrow else (radius,)
        if self._work.shape[0] < relative.shape[0] * p.neurons:  # room for the products
            self._work = np.empty(2 * relative.shape[0] * p.neurons)
        travels = free_travels(
            self.codebook,
            relative,
            radii,
            q.horizon_m,
            self._work,
            kernels=self.kernels,
            fused=self._fused,
        )
        free = travels[0]
        self.free_m = free
        reach = max(min(q.horizon_m, distance), q.stop_distance_m + 1e-6)
        if self.kernels is not None and q.grade_power == 1.0:  # the same stimulus, compiled
            bare = travels[1] if narrow else free
            self.kernels.plus_stimulus(
                self._target,
                free,
                bare,
                narrow,
                reach - q.stop_distance_m,
                q.stop_distance_m,
                q.narrow_weight,
                p.obstacle_level,
                self._stimulus,
            )
            self._brake_free = bare
            return
        grade = self._grade(free, reach)
        if narrow:
            bare = travels[1]
            bare_grade = self._grade(bare, reach)
            bare_grade *= q.narrow_weight
            np.maximum(grade, bare_grade, out=grade)
            free = bare
        np.multiply(self._target, grade, out=self._stimulus)
        self._stimulus[free <= q.stop_distance_m] = p.obstacle_level
        self._brake_free = free

    def _grade(self, free_m: FloatArray, reach_m: float) -> FloatArray:
        """``clip((L - stop) / (reach - stop), 0, 1) ** grade_power``, in place in a new array
        (``np.clip``'s values, without its wrapper)."""
        q = self.plus
        grade = free_m - q.stop_distance_m
        grade /= reach_m - q.stop_distance_m
        np.maximum(grade, 0.0, out=grade)
        np.minimum(grade, 1.0, out=grade)
        if q.grade_power != 1.0:
            grade **= q.grade_power
        return grade

    def _limit_speed(self, yaw_rad: float, speed_mps: float, angular_radps: float) -> float:
        """Never faster than what stops within the free travel straight ahead, nor than what
        stops on a free path while turning at ``angular_radps`` (:meth:`_arc_is_free`)."""
        q = self.plus
        if q.brake_decel_mps2 <= 0.0:
            return speed_mps
        n = self.params.neurons
        ahead = round(yaw_rad / (2.0 * math.pi) * n) % n
        room = max(0.0, float(self._brake_free[ahead]) - q.stop_distance_m)
        speed = min(speed_mps, math.sqrt(2.0 * q.brake_decel_mps2 * room))
        angular = max(
            -self.robot.max_angular_radps, min(self.robot.max_angular_radps, angular_radps)
        )
        if speed <= 0.0 or angular == 0.0 or self._arc_is_free(yaw_rad, speed, angular):
            return speed
        # Slower is shorter and turns less before it stands: halve the step to the fastest
        # speed whose braking path is free (a standing robot's is).
        low, high = 0.0, speed
        for _ in range(ARC_BISECTIONS):
            mid = 0.5 * (low + high)
            if self._arc_is_free(yaw_rad, mid, angular):
                low = mid
            else:
                high = mid
        return low

    def _arc_is_free(self, yaw_rad: float, speed_mps: float, angular_radps: float) -> bool:
        """Whether the robot, braking from ``speed_mps`` at ``brake_decel_mps2`` while it keeps
        turning at ``angular_radps``, stops without its disk touching an obstacle point.

        The straight check looks along the heading only; on a curve the disk leaves that line
        and its side can meet what lies off it. The path is sampled every :data:`ARC_STEP_M`,
        and each sample's disk, of the robot's own radius (contact, not the controller's
        margins: a robot passing a gap with less than its margins may go on), must hold no
        obstacle point; between two samples 5 cm apart the swept disk reaches at most
        ``r - sqrt(r^2 - 0.025^2)`` (1.3 mm at r = 0.25 m) beyond theirs. Points already within
        the radius (a collision, or an echo inside the body) are the straight check's: it stops
        every direction that approaches them."""
        decel = self.plus.brake_decel_mps2
        stop_s = speed_mps / decel
        length_m = 0.5 * speed_mps * stop_s
        radius = self.robot.radius_m
        points = self._relative
        d2 = np.einsum("ij,ij->i", points, points)
        near = (d2 <= (length_m + radius) ** 2) & (d2 >= radius * radius)
        if not np.any(near):
            return True
        points = points[near]
        steps = max(1, math.ceil(length_m / ARC_STEP_M))
        t = np.linspace(0.0, stop_s, steps + 1)
        # Midpoint rule on each step of the brake: the distance of each step exactly, its
        # direction the heading halfway through it.
        travelled = speed_mps * t - 0.5 * decel * t * t
        step = np.diff(travelled)
        heading = yaw_rad + angular_radps * 0.5 * (t[1:] + t[:-1])
        path = np.stack((np.cumsum(step * np.cos(heading)), np.cumsum(step * np.sin(heading))), 1)
        gaps = path[:, None, :] - points[None, :, :]
        return bool(np.min(np.einsum("ijk,ijk->ij", gaps, gaps)) >= radius * radius)


#: The braking path is checked every this much travel, m.
ARC_STEP_M = 0.05
#: Halvings of the speed on a blocked braking path (the speed to 1/256 of its first value).
ARC_BISECTIONS = 8
