"""The field of eq. 1-11: the behaviours the paper relies on."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from nfdrive import compiled
from nfdrive.compiled import FAST_EXP_MAX, FAST_EXP_MIN, FAST_EXP_ULP, FAST_SIGMOID_RELATIVE
from nfdrive.field import (
    DEFAULT_FIELD,
    CirculantInteraction,
    DenseInteraction,
    FieldParams,
    KernelParams,
    NeuralField,
    OutputFunction,
    angular_distances,
    circle_angles,
    circle_codebook,
    circle_interaction,
    codebook_interaction,
    select,
    speed_factor,
    target_stimulus,
)
from nfdrive.field.dynamics import FAST_EXP_MIN_NEURONS
from nfdrive.field.kernel import CIRCULANT_MIN_NEURONS, MEASURED_APPLY_US

KERNELS = compiled.kernels()

N = 180
DT = 0.02


def make_field(n: int = N, params: FieldParams = DEFAULT_FIELD) -> NeuralField:
    return NeuralField(params, circle_interaction(n, params.kernel), n)


def settle(field: NeuralField, stimulus: np.ndarray, seconds: float) -> None:
    for _ in range(round(seconds / DT)):
        field.step(stimulus, DT)


def target_at(deg: float, n: int = N, gain: float = 2.0) -> np.ndarray:
    rad = np.radians(deg)
    return target_stimulus(circle_codebook(n), np.array([np.cos(rad), np.sin(rad)]), gain)


def active_clusters(activation: np.ndarray) -> int:
    active = activation >= 0.0
    return int(np.sum(active & ~np.roll(active, 1)))


def test_target_alone_gives_one_peak_at_the_target() -> None:
    field = make_field()
    settle(field, target_at(40.0), 1.0)
    selection = select(field.activation)
    assert not selection.collapsed
    assert abs(np.degrees(circle_angles(N)[selection.index]) - 40.0) <= 360.0 / N
    assert active_clusters(field.activation) == 1


def test_bimodal_stimulus_gives_unimodal_activation() -> None:
    stimulus = np.maximum(target_at(10.0), 0.95 * target_at(190.0))
    field = make_field()
    settle(field, stimulus, 2.0)
    assert active_clusters(field.activation) == 1
    # The peak sits on one of the two stimulus maxima, not between them.
    peak_deg = np.degrees(circle_angles(N)[select(field.activation).index]) % 360.0
    assert min(abs(peak_deg - 10.0), abs(peak_deg - 190.0)) < 15.0


def test_established_peak_holds_against_larger_stimulus_far_away() -> None:
    angles = circle_angles(N)
    field = make_field()
    settle(field, target_at(0.0), 1.0)
    # a2 hysteresis: a weak stimulus under the peak, the full C' almost opposite.
    weak_here = np.where(np.abs(angles) < 0.3, 0.6, 0.0)
    strong_there = np.where(np.abs(np.abs(angles) - np.pi) < 0.6, 2.0, 0.0)
    settle(field, weak_here + strong_there, 4.0)
    selection = select(field.activation)
    assert not selection.collapsed
    assert abs(angles[selection.index]) < 0.3
    assert not np.any(field.activation[np.abs(angles) > 1.5] >= 0.0)


def test_without_the_established_peak_the_larger_stimulus_wins() -> None:
    """The same stimulus from rest: so the hysteresis above is memory, not a bias."""
    angles = circle_angles(N)
    field = make_field()
    stimulus = np.where(np.abs(angles) < 0.3, 0.6, 0.0) + np.where(
        np.abs(np.abs(angles) - np.pi) < 0.6, 2.0, 0.0
    )
    settle(field, stimulus, 2.0)
    assert abs(abs(angles[select(field.activation).index]) - np.pi) < 0.6


def test_peak_collapses_under_obstacles_everywhere_and_reforms_in_a_gap() -> None:
    angles = circle_angles(N)
    field = make_field()
    settle(field, target_at(0.0), 1.0)
    settle(field, np.full(N, -4.0), 1.0)
    assert select(field.activation).collapsed
    assert speed_factor(select(field.activation), 2.0) == 0.0
    gap = target_at(0.0)
    gap[np.abs(angles - np.radians(100.0)) > np.radians(20.0)] = -4.0
    settle(field, gap, 2.0)
    selection = select(field.activation)
    assert not selection.collapsed
    assert abs(np.degrees(angles[selection.index]) - 100.0) < 20.0


def test_peak_height_and_speed_fall_as_the_peak_is_pushed_off_target() -> None:
    angles = circle_angles(N)
    speeds = []
    # A wider and wider obstacle across the target direction (a little more on the left).
    for block_deg in (0.0, 45.0, 100.0):
        field = make_field()
        stimulus = target_at(0.0)
        if block_deg:
            blocked = (angles > np.radians(-block_deg)) & (angles < np.radians(block_deg + 10.0))
            stimulus[blocked] = -4.0
        settle(field, stimulus, 2.0)
        speeds.append(speed_factor(select(field.activation), 1.0))
    assert speeds[0] > speeds[1] > speeds[2] > 0.0


@pytest.mark.parametrize("gufuncs", [True, False], ids=["gufuncs", "np.fft"])
@pytest.mark.parametrize("n", [16, 90, 360, 1440])
def test_fft_interaction_equals_the_dense_kernel(n: int, gufuncs: bool) -> None:
    params = DEFAULT_FIELD.kernel
    dense = codebook_interaction(circle_codebook(n), params, 2.0 * np.pi / n)
    first_row = dense.weights[0]
    fast = CirculantInteraction(first_row, fast=gufuncs)
    output = np.random.default_rng(n).random(n)
    np.testing.assert_allclose(fast.apply(output), dense.apply(output), atol=1e-10)
    chosen = circle_interaction(n, params)
    np.testing.assert_allclose(chosen.apply(output), dense.apply(output), atol=1e-10)
    assert isinstance(chosen, CirculantInteraction | DenseInteraction)


def test_kernel_is_periodic_and_arccos_is_clipped() -> None:
    codebook = circle_codebook(64) * (1.0 + 1e-12)  # dot products just above 1
    delta = angular_distances(codebook)
    assert np.all(np.isfinite(delta))
    weights = KernelParams(8.0, 0.4, 4.0).weights(delta)
    # Neighbours across the seam (index 0 and 63) interact like any neighbours.
    assert weights[0, 63] == pytest.approx(weights[10, 11])


def test_same_peak_at_any_resolution() -> None:
    peaks = []
    for n in (90, 360, 1440):
        field = make_field(n)
        settle(field, target_at(0.0, n), 1.0)
        peaks.append(select(field.activation).peak)
    assert max(peaks) - min(peaks) < 0.05


def test_step_output_function_also_gives_a_single_stable_peak() -> None:
    params = FieldParams(
        tau_s=DEFAULT_FIELD.tau_s,
        resting_level=DEFAULT_FIELD.resting_level,
        kernel=DEFAULT_FIELD.kernel,
        output=OutputFunction.STEP,
    )
    field = make_field(params=params)
    settle(field, np.maximum(target_at(0.0), 0.95 * target_at(180.0)), 2.0)
    assert active_clusters(field.activation) == 1


def test_no_direction_when_every_neuron_is_below_zero() -> None:
    selection = select(np.full(10, -0.1))
    assert selection.collapsed
    assert selection.index == -1
    assert select(np.array([-1.0, 0.0, -2.0])).index == 1  # at zero counts as active


def test_euler_step_refuses_an_unstable_ratio() -> None:
    field = make_field()
    with pytest.raises(ValueError, match="dt/tau"):
        field.step(np.zeros(N), 2.0 * DEFAULT_FIELD.tau_s)


def test_target_stimulus_range_and_the_target_itself() -> None:
    stimulus = target_at(30.0, gain=3.0)
    assert stimulus.max() == pytest.approx(3.0, abs=1e-3)
    assert stimulus.min() == pytest.approx(0.0, abs=1e-3)
    at_target = target_stimulus(circle_codebook(8), np.zeros(2), 3.0)
    np.testing.assert_allclose(at_target, 1.5)


# -- the fast step against the paths it replaces --------------------------------------------


def stepped(field: NeuralField, stimuli: list[np.ndarray], steps: int) -> np.ndarray:
    for k in range(steps):
        field.step(stimuli[k * len(stimuli) // steps], DT)
    return field.activation.copy()


@pytest.mark.parametrize("n", [256, 360, 361, 1440, 5760])
def test_the_fft_through_numpys_gufuncs_steps_exactly_as_np_fft(n: int) -> None:
    """Where numpy has them (numpy >= 2) the transforms skip np.fft's Python wrappers; the
    activations on the same inputs are the same to the last bit as through np.fft, the path
    kept as the fallback for other numpy versions."""
    chosen = circle_interaction(n, DEFAULT_FIELD.kernel)
    row = codebook_interaction(circle_codebook(n), DEFAULT_FIELD.kernel, 2.0 * np.pi / n).weights[0]
    fast = CirculantInteraction(row)
    wrapped = CirculantInteraction(row, fast=False)
    assert not wrapped.uses_gufuncs
    assert fast.uses_gufuncs == (importlib.util.find_spec("numpy.fft._pocketfft_umath") is not None)
    assert isinstance(chosen, CirculantInteraction)
    stimuli = [target_at(40.0, n), np.maximum(target_at(10.0, n), 0.95 * target_at(190.0, n))]
    a = stepped(NeuralField(DEFAULT_FIELD, fast, n), stimuli, 120)
    b = stepped(NeuralField(DEFAULT_FIELD, wrapped, n), stimuli, 120)
    np.testing.assert_array_equal(a, b)
    assert select(a).peak > 0.0  # a real peak formed: the comparison is not of resting fields


def test_the_sigmoid_output_is_the_clipped_logistic_to_the_last_bit() -> None:
    """The output function clips exp's argument at 60 only: below -60, 1 + exp(x) is 1.0
    whether clipped or not, so it equals the logistic with both clips of before."""
    u = np.concatenate(
        [np.linspace(-30.0, 30.0, 20001), [-np.inf, np.inf, -15.0, 15.0, -14.999, 1e-300]]
    )
    field = NeuralField(
        DEFAULT_FIELD,
        circle_interaction(u.size, DEFAULT_FIELD.kernel),
        u.size,
        fast_exp_min_neurons=u.size + 1,  # the C library's exp at this size too
    )
    field.activation[:] = u
    beta = DEFAULT_FIELD.output_beta
    expected = 1.0 / (1.0 + np.exp(np.clip(-beta * u, -60.0, 60.0)))
    np.testing.assert_array_equal(field.output(), expected)


def test_dense_below_the_measured_crossover_fft_from_it() -> None:
    table = MEASURED_APPLY_US
    below = [n for n in table if n < CIRCULANT_MIN_NEURONS]
    # The table's crossover: the FFT is the cheaper one from there on, not just below it.
    assert all(table[n][1] < table[n][0] for n in table if n >= CIRCULANT_MIN_NEURONS)
    assert table[max(below)][0] <= table[max(below)][1]
    for n in (16, 90, 180, CIRCULANT_MIN_NEURONS - 1):
        assert isinstance(circle_interaction(n, DEFAULT_FIELD.kernel), DenseInteraction)
    for n in (CIRCULANT_MIN_NEURONS, 360, 5760):
        assert isinstance(circle_interaction(n, DEFAULT_FIELD.kernel), CirculantInteraction)


# -- the fast exponentials of the large fields ------------------------------------------------


def _ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance in ulp between positive finite doubles."""
    return np.abs(a.view(np.int64) - b.view(np.int64))


@pytest.mark.skipif(KERNELS is None, reason="numba is not installed")
def test_the_fast_exponential_is_within_one_ulp_of_the_c_library_over_its_range() -> None:
    assert KERNELS is not None
    low, high = FAST_EXP_MIN, FAST_EXP_MAX
    ln2 = np.log(2.0)
    k = np.arange(np.ceil(low / ln2), np.floor(high / ln2) + 1)
    x = np.concatenate(
        [
            np.linspace(low, high, 2_000_001),
            np.random.default_rng(17).uniform(low, high, 1_000_000),
            np.random.default_rng(18).uniform(-1.0, 1.0, 200_000),
            # where the reduction's k changes, and the integers of k ln2 themselves
            np.nextafter((k + 0.5) * ln2, -np.inf),
            np.nextafter((k + 0.5) * ln2, np.inf),
            k * ln2,
            [low, high, 0.0, -0.0, 1e-300, -1e-300],
        ]
    )
    x = x[(x >= low) & (x <= high)]
    fast = np.empty_like(x)
    KERNELS.fast_exp(x, fast)
    assert int(_ulps(fast, np.exp(x)).max()) <= FAST_EXP_ULP


@pytest.mark.skipif(KERNELS is None, reason="numba is not installed")
def test_the_fast_sigmoid_is_the_c_librarys_within_its_bound_and_exact_at_the_clips() -> None:
    """Its argument is clipped at -40 too: there ``1 + exp(x)`` is 1.0, as for any lower x,
    so below it (and above the clip at 60) it is the C library's sigmoid exactly."""
    assert KERNELS is not None
    beta = DEFAULT_FIELD.output_beta
    u = np.concatenate(
        [np.linspace(-16.0, 11.0, 1_000_001), [-np.inf, np.inf, -1e300, 1e300, -15.0, 10.0]]
    )
    fast, exact = np.empty_like(u), np.empty_like(u)
    KERNELS.fast_sigmoid(u, -beta, fast)
    KERNELS.sigmoid(u, -beta, exact)
    np.testing.assert_allclose(fast, exact, rtol=FAST_SIGMOID_RELATIVE, atol=0.0)
    clipped = (-beta * u >= FAST_EXP_MAX) | (-beta * u <= FAST_EXP_MIN)
    assert clipped.sum() > 1000
    np.testing.assert_array_equal(fast[clipped], exact[clipped])
    nan = np.array([np.nan])
    KERNELS.fast_sigmoid(nan, -beta, nan)
    assert np.isnan(nan[0])  # a broken activation shows, as through the C library's exp


def test_only_the_large_fields_take_the_fast_exponentials() -> None:
    """Every shipped configuration (360 planar neurons, the arm's 114) keeps the C library's
    exponentials, so its runs are bit for bit those without numba."""
    assert 360 < FAST_EXP_MIN_NEURONS <= 1440
    for n, expected in ((114, False), (360, False), (FAST_EXP_MIN_NEURONS - 1, False)):
        assert make_field(n).fast_exp is expected
    for n in (FAST_EXP_MIN_NEURONS, 1440, 5760):
        assert make_field(n).fast_exp is (KERNELS is not None)
        field = make_field(n)
        field.kernels = None
        assert not field.fast_exp  # numpy alone: the C library's exp
        assert not NeuralField(
            DEFAULT_FIELD,
            circle_interaction(n, DEFAULT_FIELD.kernel),
            n,
            fast_exp_min_neurons=n + 1,
        ).fast_exp
