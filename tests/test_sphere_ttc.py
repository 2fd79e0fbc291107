"""The neural sphere (neural gas codebook) and time-to-contact (eq. 12-16)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nfdrive.control.arm import SPHERE_FIELD
from nfdrive.field import (
    SPHERE_NEURONS,
    NeuralField,
    codebook_interaction,
    contact_blocked,
    neural_gas_sphere,
    pair_codebook,
    sphere_codebook,
    target_stimulus,
    target_time,
    time_to_contact,
    uniformity,
)
from nfdrive.field.sphere import SPHERE_AREA, NeuralGasParams, random_directions


def test_the_neural_sphere_is_114_unit_vectors_spread_evenly() -> None:
    codebook = sphere_codebook()
    assert codebook.shape == (SPHERE_NEURONS, 3)
    np.testing.assert_allclose(np.linalg.norm(codebook, axis=1), 1.0, atol=1e-12)
    learned = uniformity(codebook)
    scattered = uniformity(random_directions(SPHERE_NEURONS, np.random.default_rng(0)))
    # Nearest neighbours about 16 degrees apart, nobody crowded: far more even than chance.
    assert learned.spread < 0.15 < scattered.spread
    assert learned.min_rad > 0.6 * learned.mean_rad
    assert 0.25 < learned.mean_rad < 0.32
    # No hemisphere left empty: the mean direction is near the centre.
    assert float(np.linalg.norm(codebook.mean(axis=0))) < 0.05


def test_the_neural_sphere_is_deterministic_and_cached_read_only() -> None:
    quick = NeuralGasParams(samples=2000)
    np.testing.assert_array_equal(neural_gas_sphere(30, 7, quick), neural_gas_sphere(30, 7, quick))
    assert not np.array_equal(neural_gas_sphere(30, 7, quick), neural_gas_sphere(30, 8, quick))
    assert sphere_codebook() is sphere_codebook()
    with pytest.raises(ValueError, match="read-only"):
        sphere_codebook()[0, 0] = 1.0


def test_time_to_contact_matches_hand_computed_cases() -> None:
    # d0 = 0.5 m; a step of dt = 0.1 s brings it to 0.4, 0.5 and 0.6 m.
    t = time_to_contact(0.5, np.array([0.4, 0.5, 0.6, 0.0]), 0.1)
    assert t[0] == pytest.approx(0.5 * 0.1 / 0.1)  # eq. 14: 0.5 s
    assert t[1] == math.inf  # distance constant: never
    assert t[2] == math.inf  # distance grows: never (negative in eq. 14)
    assert t[3] == pytest.approx(0.1)  # contact within the step
    # Elementwise d0, as per link-obstacle pair.
    t = time_to_contact(np.array([1.0, 0.2]), np.array([[0.9, 0.3], [1.1, 0.1]]), 0.5)
    np.testing.assert_allclose(t, [[5.0, math.inf], [math.inf, 1.0]])


def test_time_to_contact_is_never_for_an_infinite_closing_and_keeps_nan() -> None:
    inf, nan = math.inf, math.nan
    d0 = np.array([1.0, 1.0, inf, nan, -inf, 0.5, 0.5])
    d_step = np.array([-inf, inf, 0.5, 0.5, 0.0, 0.5, 0.25])
    t = time_to_contact(d0, d_step, 0.1)
    # Closing by an infinite amount or not at all: never. A NaN distance: NaN, as before.
    assert t[0] == math.inf  # moves away infinitely
    assert t[1] == math.inf  # approaches by an infinite amount
    assert t[2] == math.inf
    assert math.isnan(t[3])
    assert t[4] == math.inf
    assert t[5] == math.inf
    assert t[6] == pytest.approx(0.5 * 0.1 / 0.25)
    out = np.empty(7)
    assert time_to_contact(d0, d_step, 0.1, out=out) is out


def test_in_contact_only_moving_away_is_free() -> None:
    t = time_to_contact(-0.01, np.array([-0.02, -0.01, 0.0]), 0.1)
    assert t[0] == 0.0
    assert t[1] == math.inf
    assert t[2] == math.inf


def test_eq_16_blocks_contacts_before_the_target() -> None:
    t_target = target_time(0.6, 0.2)  # eq. 15
    assert t_target == pytest.approx(3.0)
    blocked = contact_blocked(np.array([0.5, 2.999, 3.0, math.inf]), t_target)
    np.testing.assert_array_equal(blocked, [True, True, False, False])
    with pytest.raises(ValueError, match="speed_mps"):
        target_time(1.0, 0.0)


def test_the_arm_angle_codebook_has_two_opposite_directions() -> None:
    pair = pair_codebook()
    assert pair.shape == (2, 1)
    assert float(pair[0, 0]) == -float(pair[1, 0]) == 1.0


def sphere_field() -> tuple[np.ndarray, NeuralField]:
    codebook = sphere_codebook()
    n = codebook.shape[0]
    interaction = codebook_interaction(codebook, SPHERE_FIELD.kernel, SPHERE_AREA / n)
    return codebook, NeuralField(SPHERE_FIELD, interaction, n)


def settle(field: NeuralField, stimulus: np.ndarray, seconds: float) -> np.ndarray:
    for _ in range(round(seconds / 0.01)):
        field.step(stimulus, 0.01)
    return field.activation


def test_the_sphere_field_forms_one_peak_that_holds_and_collapses() -> None:
    codebook, field = sphere_field()
    ahead, behind = np.array([1.0, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0])
    u = settle(field, target_stimulus(codebook, ahead, 2.0), 1.0)
    assert float(codebook[np.argmax(u)] @ ahead) > math.cos(0.3)
    # Two equally good targets, opposite: one peak, all on one side.
    field.reset()
    both = np.maximum(target_stimulus(codebook, ahead, 2.0), target_stimulus(codebook, behind, 2.0))
    u = settle(field, both, 1.0)
    sides = np.sign(codebook[u >= 0.0] @ ahead)
    assert sides.size > 0
    assert abs(sides.sum()) == sides.size
    # Hysteresis: an established peak holds on 0.3 C' while C' lies opposite.
    field.reset()
    settle(field, target_stimulus(codebook, ahead, 2.0), 1.0)
    moved = np.maximum(
        target_stimulus(codebook, behind, 2.0), 0.3 * target_stimulus(codebook, ahead, 2.0)
    )
    u = settle(field, moved, 0.5)
    assert float(codebook[np.argmax(u)] @ ahead) > 0.9
    # Every direction blocked: the peak collapses.
    u = settle(field, np.full(codebook.shape[0], -4.0), 0.5)
    assert u.max() < 0.0
