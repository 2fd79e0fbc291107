"""Issue 17's fast planar paths against the reference (the code as it was): the same numbers.

Every fast path runs twice, on the compiled kernels (``nfdrive.compiled``, where numba is
installed) and on numpy alone, and each must give what :mod:`nfdrive.control.reference` gives,
bit for bit: the blocked directions, the free travel, the obstacle memory, the visited-places
penalty, the field, and whole runs of both controllers tick by tick.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest

from nfdrive import compiled
from nfdrive.compiled import FAST_SIGMOID_RELATIVE, Kernels
from nfdrive.control import PlanarController, PlanarParams, blocked_directions
from nfdrive.control.planar_plus import (
    PlanarPlusController,
    PlusParams,
    first_per_cell,
    free_travels,
    fused_products_match,
)
from nfdrive.control.reference import (
    ReferencePlanarController,
    ReferencePlanarPlusController,
    reference_blocked_directions,
    reference_free_travel,
)
from nfdrive.drivers.base import PlanarDriver
from nfdrive.field import (
    DEFAULT_FIELD,
    NeuralField,
    circle_codebook,
    circle_interaction,
    select,
)
from nfdrive.field.dynamics import FAST_EXP_MIN_NEURONS
from nfdrive.field.kernel import CIRCULANT_MIN_NEURONS
from nfdrive.interfaces import Goal2D, PlanarObservation
from nfdrive.kinds.planar import PlanarConfig
from nfdrive.navbench.runner import default_robot_path
from nfdrive.runtime.config import load_config
from nfdrive.runtime.service import create_driver

KERNELS = compiled.kernels()

#: Both paths: the compiled kernels (skipped without numba) and numpy alone.
PATHS = [
    pytest.param(
        KERNELS,
        id="compiled",
        marks=pytest.mark.skipif(KERNELS is None, reason="numba is not installed"),
    ),
    pytest.param(None, id="numpy"),
]


@pytest.mark.parametrize("kernels", PATHS)
@pytest.mark.parametrize("seed", range(12))
def test_blocked_directions_are_the_reference_ones(kernels: Kernels | None, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.choice([8, 36, 90, 360, 361]))
    # Mostly a few beams, whose intervals seldom cover each other's edges; some full scans.
    beams = int(rng.integers(0, 400 if seed % 4 == 0 else 12))
    angles = rng.uniform(-3 * math.pi, 3 * math.pi, beams)
    ranges = np.where(rng.random(beams) < 0.2, np.inf, rng.uniform(0.0, 8.0, beams))
    ranges[: min(3, beams)] = rng.uniform(0.0, 0.2, min(3, beams))  # inside the robot
    widths = rng.uniform(0.0, 1.5, beams) if seed % 2 else None
    radius, threshold = float(rng.uniform(0.05, 1.0)), float(rng.uniform(0.1, 8.0))
    want = reference_blocked_directions(n, angles, ranges, radius, threshold, widths)
    got = blocked_directions(n, angles, ranges, radius, threshold, widths, kernels)
    np.testing.assert_array_equal(got, want)


#: The free travel's three ways: compiled with the products where needed, compiled on the BLAS
#: product, numpy.
TRAVEL_PATHS = [
    pytest.param(KERNELS, True, id="compiled-fused", marks=PATHS[0].marks),
    pytest.param(KERNELS, False, id="compiled", marks=PATHS[0].marks),
    pytest.param(None, False, id="numpy"),
]


@pytest.mark.parametrize(("kernels", "fused"), TRAVEL_PATHS)
@pytest.mark.parametrize("seed", range(12))
def test_free_travel_is_the_reference_one(kernels: Kernels | None, fused: bool, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.choice([8, 90, 360, 361]))
    directions = circle_codebook(n)
    if fused:  # as the controller does: only where the check passes on this machine
        assert fused_products_match(directions, kernels)
    count = int(rng.choice([0, 1, 2, 3, 40, 600]))
    points = rng.uniform(-3.0, 3.0, (count, 2))
    points[: count // 10] *= 0.05  # some inside the disk, one at its centre
    if count:
        points[0] = 0.0
    radii = (0.3, 0.26)
    got = free_travels(directions, points, radii, 2.0, kernels=kernels, fused=fused)
    for radius, travel in zip(radii, got, strict=True):
        want = reference_free_travel(directions, points, radius, 2.0)
        np.testing.assert_array_equal(travel, want)


@pytest.mark.parametrize(("kernels", "fused"), TRAVEL_PATHS)
def test_free_travel_with_one_point_in_reach_is_the_reference_one(
    kernels: Kernels | None, fused: bool
) -> None:
    # One point within the horizon: the reference's product is a matrix-vector one.
    directions = circle_codebook(360)
    points = np.array([[0.9, 0.35], [40.0, -3.0], [-25.0, 7.0]])
    got = free_travels(directions, points, (0.3, 0.26), 2.0, kernels=kernels, fused=fused)
    for radius, travel in zip((0.3, 0.26), got, strict=True):
        want = reference_free_travel(directions, points, radius, 2.0)
        np.testing.assert_array_equal(travel, want)
        assert travel.min() < 1.0  # the point blocks some directions


def test_the_compiled_products_are_checked_against_blas_before_use() -> None:
    # Without kernels there is nothing to check; with them, the check must run BLAS itself
    # (a product of two points and more, as the free travel uses it).
    assert not fused_products_match(circle_codebook(360), None)
    if KERNELS is not None:
        directions = circle_codebook(90)
        points = np.random.default_rng(0).normal(0.0, 2.0, (7, 2))
        products = KERNELS.fma_products(directions, points)
        assert products.shape == (90, 7)
        assert np.allclose(products, directions @ points.T, rtol=0.0, atol=1e-14)


@pytest.mark.parametrize("seed", range(8))
def test_first_per_cell_is_numpy_unique(seed: int) -> None:
    rng = np.random.default_rng(seed)
    scale = [2, 40, 10**4, 10**9][seed % 4]  # a table, a sort, and keys that need the general way
    cells = rng.integers(-scale, scale, (int(rng.integers(1, 300)), 2))
    np.testing.assert_array_equal(
        first_per_cell(cells), np.unique(cells, axis=0, return_index=True)[1]
    )


@pytest.mark.parametrize("kernels", PATHS)
@pytest.mark.parametrize("n", [90, 256, 360, 361, 1440, 5760])
def test_the_field_steps_as_before(kernels: Kernels | None, n: int) -> None:
    """Compiled, the FFT-sized fields take the whole step in one call (numpy's own transform
    loops called from the kernel, even and odd sizes); every path steps as numpy does, bit for
    bit below ``FAST_EXP_MIN_NEURONS``. From there on the compiled sigmoid's exponentials are
    the fast ones (``tests/test_field.py`` bounds them), and each step from the same state is
    the numpy path's within what that bound allows: the sigmoid's relative error
    ``FAST_SIGMOID_RELATIVE`` changes ``sum_j w_ij f_j`` by at most that times
    ``sum_j |w_ij|`` (``f <= 1``), and the update scales it by ``dt / tau``; twice that, for the
    transforms' own rounding of a slightly different input, and two ulp of the activation for
    the update's rounding on either side. (Seen: at most 1 ulp of the activation, 4.4e-16 to
    8.9e-16, against a bound of 1.3e-14; and no drift: 300 steps apart, 8.9e-16.)"""
    rng = np.random.default_rng(3)
    fast = NeuralField(DEFAULT_FIELD, circle_interaction(n, DEFAULT_FIELD.kernel), n)
    fast.kernels = kernels
    assert fast.compiled_step == (kernels is not None and n >= CIRCULANT_MIN_NEURONS)
    assert fast.fast_exp == (kernels is not None and n >= FAST_EXP_MIN_NEURONS)
    numpy_only = NeuralField(DEFAULT_FIELD, circle_interaction(n, DEFAULT_FIELD.kernel), n)
    numpy_only.kernels = None
    ratio = 0.02 / DEFAULT_FIELD.tau_s
    index = np.arange(n)
    row = DEFAULT_FIELD.kernel.weights(2.0 * np.pi * np.minimum(index, n - index) / n)
    lateral_bound = FAST_SIGMOID_RELATIVE * float(np.abs(row * (2.0 * np.pi / n)).sum())
    for _ in range(300):
        stimulus = rng.uniform(-4.0, 2.0, n)
        if not fast.fast_exp:
            np.testing.assert_array_equal(
                fast.step(stimulus, 0.02), numpy_only.step(stimulus, 0.02)
            )
            continue
        fast.activation[:] = numpy_only.activation
        got, want = fast.step(stimulus, 0.02), numpy_only.step(stimulus, 0.02)
        bound = 2.0 * ratio * lateral_bound + 2.0 * np.spacing(np.abs(want))
        assert np.all(np.abs(got - want) <= bound)
    assert select(numpy_only.activation).peak > 0.0 or n < FAST_EXP_MIN_NEURONS


def _barn() -> PlanarConfig:
    return load_config(default_robot_path())


def _run_side_by_side(
    config: PlanarConfig,
    reference: PlanarController,
    candidates: list[PlanarController],
    ticks: int,
) -> int:
    """Drive the simulated robot with ``reference`` and feed every observation to the
    candidates too; their outputs must be the reference's bit for bit. Returns the ticks run."""
    driver = create_driver(config)
    assert isinstance(driver, PlanarDriver)
    driver.configure()
    driver.activate()
    goal = driver.suggested_goal()
    assert isinstance(goal, Goal2D)
    period_ns = config.service.period_ns
    for tick in range(ticks):
        observation: PlanarObservation = driver.read(tick * period_ns)
        want = reference.update(observation, goal, tick * period_ns, 1e-9 * period_ns)
        for candidate in candidates:
            got = candidate.update(observation, goal, tick * period_ns, 1e-9 * period_ns)
            np.testing.assert_array_equal(got.stimulus, want.stimulus)
            np.testing.assert_array_equal(got.activation, want.activation)
            assert got.command == want.command
            assert got.selected_index == want.selected_index
            if isinstance(candidate, PlanarPlusController):
                assert isinstance(reference, PlanarPlusController)
                np.testing.assert_array_equal(candidate.free_m, reference.free_m)
                np.testing.assert_array_equal(candidate._points, reference._points)
        driver.write(want.command)
    driver.close()
    return ticks


def _both_paths(make: Callable[[], PlanarController]) -> list[PlanarController]:
    """The controller on numpy alone, and on the compiled kernels where they exist."""
    numpy_only = make()
    numpy_only.use_kernels(None)
    return [numpy_only, make()] if KERNELS is not None else [numpy_only]


def test_a_barn_run_of_the_paper_controller_is_the_reference_run() -> None:
    config = _barn()
    reference = ReferencePlanarController(config.controller, config.robot)
    candidates = _both_paths(lambda: PlanarController(config.controller, config.robot))
    assert _run_side_by_side(config, reference, candidates, 300) == 300


@pytest.mark.parametrize(
    ("plus", "ticks"),
    [
        (PlusParams(), 250),
        # The merge's fallback (cells too fine for a table: no two points share one, so a
        # short memory), a visit look-ahead of many cells, the grade's exponent, no narrow
        # gaps, no memory.
        (PlusParams(memory_cell_m=1e-4, memory_s=0.5, visit_lookahead_m=40.0), 60),
        (PlusParams(grade_power=2.0, narrow_weight=0.0, memory_s=0.0), 150),
    ],
    ids=["defaults", "fallbacks", "variants"],
)
def test_a_barn_run_of_the_plus_controller_is_the_reference_run(
    plus: PlusParams, ticks: int
) -> None:
    config = _barn()
    params, robot = config.controller, config.robot
    reference = ReferencePlanarPlusController(params, robot, plus)
    candidates = _both_paths(lambda: PlanarPlusController(params, robot, plus))
    assert _run_side_by_side(config, reference, candidates, ticks) == ticks


def test_a_scan_with_sectors_gives_the_reference_stimulus() -> None:
    # Coarse sectors (a proximity sensor): the paper controller grows them as arcs, the
    # memory spreads them into rays.
    config = _barn()
    params = PlanarParams(cruise_speed_mps=0.5, inflation_m=0.05)
    robot = config.robot
    pairs: list[tuple[PlanarController, list[PlanarController]]] = [
        (
            ReferencePlanarController(params, robot),
            _both_paths(lambda: PlanarController(params, robot)),
        ),
        (
            ReferencePlanarPlusController(params, robot),
            _both_paths(lambda: PlanarPlusController(params, robot)),
        ),
    ]
    driver = create_driver(config)
    assert isinstance(driver, PlanarDriver)
    driver.configure()
    driver.activate()
    goal = driver.suggested_goal()
    assert goal is not None
    observation = driver.read(0)
    scan = dataclasses.replace(
        observation.scan, widths_rad=np.full(observation.scan.ranges_m.shape, math.radians(5.0))
    )
    sectors = dataclasses.replace(observation, scan=scan)
    for reference, candidates in pairs:
        want = reference.update(sectors, goal, 0, 0.05)
        for candidate in candidates:
            got = candidate.update(sectors, goal, 0, 0.05)
            np.testing.assert_array_equal(got.stimulus, want.stimulus)
            np.testing.assert_array_equal(got.activation, want.activation)
    driver.close()
