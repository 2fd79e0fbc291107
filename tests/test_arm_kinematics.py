"""Forward and inverse kinematics of the 7-DOF arm, and the distances of its link capsules."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nfdrive import compiled
from nfdrive.kinematics import (
    IIWA7,
    IIWA14,
    ArmModel,
    IKSolution,
    Obstacles,
    all_branches,
    branch_of,
    forward_kinematics,
    inverse_kinematics,
    link_clearances,
    min_clearance,
    point_segment_distance,
    reference,
    segment_box_distance,
    segment_segment_distance,
    within_limits,
)

MODELS = [IIWA14, IIWA7]


def regular_configurations(model: ArmModel, rng: np.random.Generator, n: int) -> np.ndarray:
    """Random configurations inside the limits, away from the singular q2 = q4 = q6 = 0 and
    from a vertical shoulder-wrist axis, spread evenly over the eight branches."""
    q = rng.uniform(-model.limits, model.limits, size=(n, 7))
    magnitude = rng.uniform(0.1, model.limits[[1, 3, 5]], size=(n, 3))
    q[:, [1, 3, 5]] = magnitude * all_branches()[np.arange(n) % 8]
    points = forward_kinematics(model, q).points_m
    sw = points[:, 3] - points[:, 1]
    keep = np.hypot(sw[:, 0], sw[:, 1]) > 0.02 * np.linalg.norm(sw, axis=1)
    regular: np.ndarray = q[keep]
    return regular


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_the_zero_configuration_stands_straight_up(model: ArmModel) -> None:
    pose = forward_kinematics(model, np.zeros(7))
    height = model.d_bs_m + model.d_se_m + model.d_ew_m + model.d_wf_m
    np.testing.assert_allclose(pose.position_m, [0.0, 0.0, height], atol=1e-15)
    np.testing.assert_allclose(pose.rotation, np.eye(3), atol=1e-15)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_joints_round_trip_through_pose_and_arm_angle_on_every_branch(model: ArmModel) -> None:
    q = regular_configurations(model, np.random.default_rng(1), 4000)
    assert q.shape[0] > 3500
    branches = branch_of(q)
    assert len({tuple(b) for b in branches}) == 8
    pose = forward_kinematics(model, q)
    sol = inverse_kinematics(model, pose.position_m, pose.rotation, pose.arm_angle_rad, branches)
    assert sol.valid.all()
    np.testing.assert_allclose(sol.joints, q, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(sol.points_m, pose.points_m, rtol=0.0, atol=1e-9)


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    quat = rng.normal(size=(n, 4))
    w, x, y, z = (quat / np.linalg.norm(quat, axis=1, keepdims=True)).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def random_poses(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flange positions around the arm, orientations and arm angles, uniform."""
    position = rng.uniform([-0.8, -0.8, -0.2], [0.8, 0.8, 1.2], size=(n, 3))
    return position, random_rotations(rng, n), rng.uniform(-math.pi, math.pi, n)


def test_random_poses_and_arm_angles_are_met_exactly_on_every_branch() -> None:
    model = IIWA14
    position, rotation, psi = random_poses(np.random.default_rng(2), 3000)
    checked = 0
    for branch in all_branches():
        sol = inverse_kinematics(model, position, rotation, psi, branch)
        ok = sol.reachable & (np.abs(sol.joints[:, [1, 3, 5]]) > 0.05).all(axis=1)
        pose = forward_kinematics(model, sol.joints[ok])
        np.testing.assert_allclose(pose.position_m, position[ok], rtol=0.0, atol=1e-9)
        np.testing.assert_allclose(pose.rotation, rotation[ok], rtol=0.0, atol=1e-9)
        wrapped = np.angle(np.exp(1j * (pose.arm_angle_rad - psi[ok])))
        np.testing.assert_allclose(wrapped, 0.0, atol=1e-9)
        assert (branch_of(sol.joints[ok]) == branch).all()
        checked += int(ok.sum())
    assert checked > 4000


def test_the_arm_angle_moves_the_elbow_on_its_circle_only() -> None:
    model = IIWA14
    q = np.radians([10.0, 50.0, 0.0, -70.0, 20.0, 60.0, 0.0])
    pose = forward_kinematics(model, q)
    psi = np.linspace(-2.0, 2.0, 41)
    sol = inverse_kinematics(model, pose.position_m, pose.rotation, psi, branch_of(q))
    shoulder, elbow, wrist = sol.points_m[:, 1], sol.points_m[:, 2], sol.points_m[:, 3]
    np.testing.assert_allclose(wrist, np.broadcast_to(wrist[0], wrist.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(elbow - shoulder, axis=1), model.d_se_m)
    np.testing.assert_allclose(np.linalg.norm(wrist - elbow, axis=1), model.d_ew_m)
    np.testing.assert_allclose(forward_kinematics(model, sol.joints).arm_angle_rad, psi, atol=1e-9)
    assert np.ptp(elbow, axis=0).max() > 0.2


def test_out_of_reach_and_out_of_limits_are_flagged() -> None:
    model = IIWA14
    far = inverse_kinematics(model, np.array([1.5, 0.0, 0.4]), np.eye(3), 0.0, (1, 1, 1))
    assert not bool(far.reachable)
    assert not bool(far.valid)
    q = np.radians([0.0, 30.0, 0.0, 60.0, 0.0, 130.0, 0.0])  # q6 beyond 120 degrees
    assert not bool(within_limits(model, q))
    pose = forward_kinematics(model, q)
    sol = inverse_kinematics(model, pose.position_m, pose.rotation, pose.arm_angle_rad, (1, 1, 1))
    assert bool(sol.reachable)
    assert not bool(sol.valid)


# -- distances ---------------------------------------------------------------------------------


def test_point_and_segment_distances_match_hand_computed_cases() -> None:
    a, b = np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    assert point_segment_distance(np.array([0.5, 2.0, 0.0]), a, b) == pytest.approx(2.0)
    assert point_segment_distance(np.array([-3.0, 4.0, 0.0]), a, b) == pytest.approx(5.0)
    # Skew segments crossing at a distance of 1 in z.
    d = segment_segment_distance(a, b, np.array([0.5, -1.0, 1.0]), np.array([0.5, 1.0, 1.0]))
    assert d == pytest.approx(1.0)
    # Parallel, overlapping and apart: the gap between the lines.
    d = segment_segment_distance(a, b, np.array([0.5, 3.0, 0.0]), np.array([2.0, 3.0, 0.0]))
    assert d == pytest.approx(3.0)
    # Collinear, end to end with a gap of 0.5.
    d = segment_segment_distance(a, b, np.array([1.5, 0.0, 0.0]), np.array([3.0, 0.0, 0.0]))
    assert d == pytest.approx(0.5)
    # A degenerate segment is a point.
    p = np.array([0.25, 0.0, 2.0])
    assert segment_segment_distance(a, b, p, p) == pytest.approx(2.0)
    assert segment_segment_distance(p, p, a, b) == pytest.approx(2.0)


def test_segment_box_distances_match_hand_computed_cases() -> None:
    centre, half, rot = np.zeros(3), np.array([1.0, 1.0, 1.0]), np.eye(3)

    def dist(a: list[float], b: list[float]) -> float:
        return float(segment_box_distance(np.array(a), np.array(b), centre, half, rot))

    assert dist([-3.0, 0.0, 2.0], [3.0, 0.0, 2.0]) == pytest.approx(1.0)  # over a face
    assert dist([2.0, 2.0, -5.0], [2.0, 2.0, 5.0]) == pytest.approx(math.sqrt(2.0))  # an edge
    assert dist([2.0, 2.0, 2.0], [5.0, 5.0, 5.0]) == pytest.approx(math.sqrt(3.0))  # a corner
    assert dist([-5.0, 0.3, 0.2], [5.0, 0.3, 0.2]) == 0.0  # straight through
    assert dist([0.1, 0.1, 0.1], [0.2, 0.2, 0.2]) == 0.0  # inside
    # A rotated box: 45 degrees about z puts its edge at x = sqrt(2).
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    turned = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    d = segment_box_distance(
        np.array([2.0, -1.0, 0.0]), np.array([2.0, 1.0, 0.0]), centre, half, turned
    )
    assert float(d) == pytest.approx(2.0 - math.sqrt(2.0))


def test_segment_box_distance_matches_dense_sampling() -> None:
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(2, 500, 3)) * 1.5
    centre = rng.normal(size=(500, 3)) * 0.3
    half = rng.uniform(0.1, 0.6, size=(500, 3))
    got = segment_box_distance(a, b, centre, half, np.eye(3))
    t = np.linspace(0.0, 1.0, 4001)[:, None, None]
    samples = a + t * (b - a) - centre
    sampled = np.linalg.norm(np.maximum(np.abs(samples) - half, 0.0), axis=-1).min(axis=0)
    assert (got <= sampled + 1e-12).all()
    np.testing.assert_allclose(got, sampled, atol=2e-3)


def test_clearance_of_the_straight_arm_to_each_kind_of_obstacle() -> None:
    model = IIWA14
    points = forward_kinematics(model, np.zeros(7)).points_m  # the z axis up to 1.306 m
    r_upper = model.link_radii_m[1]
    sphere = Obstacles.make(spheres=[(0.5, 0.0, 0.6, 0.1)])
    assert float(min_clearance(model, points, sphere)) == pytest.approx(0.5 - 0.1 - r_upper)
    capsule = Obstacles.make(capsules=[(0.3, -1.0, 0.6, 0.3, 1.0, 0.6, 0.05)])
    assert float(min_clearance(model, points, capsule)) == pytest.approx(0.3 - 0.05 - r_upper)
    box = Obstacles.make(boxes=[(0.6, 0.0, 0.6, 0.2, 0.2, 0.05)])
    assert float(min_clearance(model, points, box)) == pytest.approx(0.4 - r_upper)
    both = Obstacles.make(spheres=[(0.35, 0.0, 0.6, 0.1)], boxes=[(0.6, 0.0, 0.6, 0.2, 0.2, 0.05)])
    assert float(min_clearance(model, points, both)) == pytest.approx(0.25 - r_upper)
    assert float(min_clearance(model, points, Obstacles.make())) == math.inf
    # Vectorised over configurations: one value each.
    many = forward_kinematics(model, np.zeros((5, 7))).points_m
    assert min_clearance(model, many, sphere).shape == (5,)


# -- the fast closed forms against the reference (the code before issue 17) --------------------

# The closed forms reorder floating-point operations (the chain's products written out, no
# Rodrigues matrix): they agree with the reference within a few units in the last place of
# quantities of order 1 (radians, metres). 1e-12 bounds that with room (the largest difference
# seen is 9e-15, 40 ulps) and is far below anything a controller or a test tolerates (the
# round trips above allow 1e-9).
AGREE = 1e-12


def wrapped(angle: np.ndarray) -> np.ndarray:
    out: np.ndarray = np.angle(np.exp(1j * angle))
    return out


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_forward_kinematics_agrees_with_the_reference_one_configuration_as_many(
    model: ArmModel,
) -> None:
    rng = np.random.default_rng(5)
    q = rng.uniform(-math.pi, math.pi, size=(3000, 7))
    q[0] = 0.0  # straight up: the shoulder-wrist axis vertical
    q[1:4, 3] = 0.0  # a straight elbow
    q[4:7, [1, 3, 5]] = 0.0  # aligned axes
    fast = forward_kinematics(model, q)
    ref = reference.reference_forward_kinematics(model, q)
    np.testing.assert_allclose(fast.position_m, ref.position_m, rtol=0.0, atol=AGREE)
    np.testing.assert_allclose(fast.rotation, ref.rotation, rtol=0.0, atol=AGREE)
    np.testing.assert_allclose(fast.points_m, ref.points_m, rtol=0.0, atol=AGREE)
    # The arm angle is undefined on a vertical shoulder-wrist axis (there both forms follow
    # the signs of zeros, in which they differ): compared everywhere else.
    sw = ref.points_m[:, 3] - ref.points_m[:, 1]
    defined = np.hypot(sw[:, 0], sw[:, 1]) > 1e-9
    assert (~defined).sum() == 4  # straight up, and the three with q2 = q4 = q6 = 0
    difference = wrapped(fast.arm_angle_rad - ref.arm_angle_rad)[defined]
    np.testing.assert_allclose(difference, 0.0, atol=AGREE)
    # One configuration runs the same closed form on floats: the batch's rows, bit for bit.
    for i in (0, 1, 5, 100, 2999):
        one = forward_kinematics(model, q[i])
        assert one.points_m.shape == (5, 3)
        assert one.rotation.shape == (3, 3)
        np.testing.assert_array_equal(one.points_m, fast.points_m[i])
        np.testing.assert_array_equal(one.rotation, fast.rotation[i])
        assert float(one.arm_angle_rad) == float(fast.arm_angle_rad[i])
        np.testing.assert_array_equal(one.position_m, fast.position_m[i])


def test_inverse_kinematics_agrees_with_the_reference_on_every_branch() -> None:
    model = IIWA14
    position, rotation, psi = random_poses(np.random.default_rng(6), 2000)
    for branch in all_branches():
        fast = inverse_kinematics(model, position, rotation, psi, branch)
        ref = reference.reference_inverse_kinematics(model, position, rotation, psi, branch)
        np.testing.assert_array_equal(fast.reachable, ref.reachable)
        np.testing.assert_array_equal(fast.valid, ref.valid)
        ok = ref.reachable
        assert ok.sum() > 500
        np.testing.assert_allclose(wrapped(fast.joints[ok] - ref.joints[ok]), 0.0, atol=AGREE)
        np.testing.assert_allclose(fast.points_m, ref.points_m, rtol=0.0, atol=AGREE)
        assert np.isfinite(fast.joints).all()  # meaningless where unreachable, never NaN
        for i in np.flatnonzero(ok)[:3]:
            one = inverse_kinematics(model, position[i], rotation[i], float(psi[i]), branch)
            np.testing.assert_array_equal(one.joints, fast.joints[i])
            np.testing.assert_array_equal(one.points_m, fast.points_m[i])
            assert bool(one.valid) == bool(fast.valid[i])
    # Leading axes broadcast as before: one pose, five arm angles, eight branches.
    pose_p, pose_r = position[0], rotation[0]
    fast = inverse_kinematics(model, pose_p, pose_r, psi[:5], all_branches()[:, None, :])
    ref = reference.reference_inverse_kinematics(
        model, pose_p, pose_r, psi[:5], all_branches()[:, None, :]
    )
    assert fast.joints.shape == ref.joints.shape == (8, 5, 7)
    assert fast.points_m.shape == (8, 5, 5, 3)
    np.testing.assert_array_equal(fast.reachable, ref.reachable)


def random_obstacles(rng: np.random.Generator, rotated: bool) -> Obstacles:
    boxes = 4
    rotations = random_rotations(rng, boxes) if rotated else np.broadcast_to(np.eye(3), (4, 3, 3))
    capsules = np.c_[rng.uniform(-0.9, 0.9, (4, 6)), rng.uniform(0.0, 0.1, 4)]
    capsules[0, 3:6] = capsules[0, :3]  # a capsule of zero length: a sphere
    return Obstacles(
        spheres=np.c_[rng.uniform(-0.9, 0.9, (5, 3)), rng.uniform(0.0, 0.2, 5)],
        capsules=capsules,
        box_centres=rng.uniform(-0.9, 0.9, (boxes, 3)),
        box_half_extents=rng.uniform(0.01, 0.3, (boxes, 3)),
        box_rotations=rotations.copy(),
    )


@pytest.mark.parametrize("rotated", [False, True], ids=["axis-aligned", "rotated boxes"])
def test_link_clearances_agree_with_the_reference_for_every_kind(rotated: bool) -> None:
    model = IIWA14
    rng = np.random.default_rng(7)
    points = forward_kinematics(model, rng.uniform(-2.0, 2.0, (200, 7))).points_m
    obstacles = random_obstacles(rng, rotated)
    fast = link_clearances(model, points, obstacles)
    ref = reference.reference_link_clearances(model, points, obstacles)
    assert fast.shape == ref.shape == (200, 4, obstacles.count)
    spheres_and_capsules = obstacles.spheres.shape[0] + obstacles.capsules.shape[0]
    # Spheres and capsules: the same operations in the same order, bit for bit.
    np.testing.assert_array_equal(fast[..., :spheres_and_capsules], ref[..., :spheres_and_capsules])
    # Boxes: the minimum of the same convex function over each piece's stationary point
    # instead of those and the knots, which are redundant; equal but for rounding.
    np.testing.assert_allclose(fast, ref, rtol=0.0, atol=AGREE)
    one = link_clearances(model, points[3], obstacles)
    np.testing.assert_array_equal(one, fast[3])
    keep = np.arange(obstacles.count) % 3 == 1
    chosen = obstacles.select(keep)
    assert chosen is obstacles.select(keep.copy())  # derived once per mask
    np.testing.assert_array_equal(link_clearances(model, points, chosen), fast[..., keep])
    assert link_clearances(model, points, Obstacles.make()).shape == (200, 4, 0)


def test_degenerate_segments_agree_with_the_reference() -> None:
    rng = np.random.default_rng(8)
    p0, p1, q0, q1 = rng.normal(size=(4, 300, 3))
    p1[:50] = p0[:50]  # points against segments
    q1[25:75] = q0[25:75]  # segments against points, and points against points
    q1[100:150] = q0[100:150] + 2.0 * (p1[100:150] - p0[100:150])  # parallel
    got = segment_segment_distance(p0, p1, q0, q1)
    np.testing.assert_array_equal(got, reference._segment_segment_distance(p0, p1, q0, q1))
    np.testing.assert_array_equal(
        point_segment_distance(q0, p0, p1), reference._point_segment_distance(q0, p0, p1)
    )
    centre, half = rng.normal(size=(300, 3)) * 0.3, rng.uniform(0.1, 0.5, (300, 3))
    np.testing.assert_allclose(
        segment_box_distance(p0, p1, centre, half, np.eye(3)),
        reference._segment_box_distance(p0, p1, centre, half, np.eye(3)),
        rtol=0.0,
        atol=AGREE,
    )


KERNELS = compiled.kernels()
needs_kernels = pytest.mark.skipif(KERNELS is None, reason="numba is not installed")


def assert_same_solution(got: IKSolution, expected: IKSolution) -> None:
    for name in ("joints", "reachable", "valid", "points_m"):
        a, b = np.asarray(getattr(got, name)), np.asarray(getattr(expected, name))
        assert a.shape == b.shape, name
        assert a.dtype == b.dtype, name
        np.testing.assert_array_equal(a, b, err_msg=name)


@needs_kernels
@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name)
def test_compiled_kinematics_are_the_numpy_ones_bit_for_bit(model: ArmModel) -> None:
    """The compiled kinematics run the same closed forms (``_forward``, ``_inverse``) on floats:
    the same joints, points, arm angles and flags as numpy, to the last bit, singular and out
    of reach poses included."""
    rng = np.random.default_rng(11)
    q = rng.uniform(-math.pi, math.pi, size=(200, 7))
    q[0] = 0.0  # straight up
    q[1, 3] = 0.0  # a straight elbow
    for joints in q:
        fast = forward_kinematics(model, joints, kernels=KERNELS)
        slow = forward_kinematics(model, joints)
        for name in ("position_m", "rotation", "points_m", "arm_angle_rad"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)
    position, rotation, psi = random_poses(rng, 300)
    position[:20] *= 3.0  # out of reach
    for branch in all_branches():
        fast_batch = inverse_kinematics(model, position, rotation[0], psi, branch, kernels=KERNELS)
        batch = inverse_kinematics(model, position, rotation[0], psi, branch)
        assert 0 < int(batch.valid.sum()) < 300
        assert_same_solution(fast_batch, batch)
        for i in (0, 25, 299):
            assert_same_solution(
                inverse_kinematics(
                    model, position[i], rotation[0], float(psi[i]), branch, kernels=KERNELS
                ),
                inverse_kinematics(model, position[i], rotation[0], float(psi[i]), branch),
            )


@needs_kernels
@pytest.mark.parametrize("rotated", [False, True], ids=["axis-aligned", "rotated boxes"])
def test_compiled_link_clearances_are_the_numpy_ones_bit_for_bit(rotated: bool) -> None:
    """Pair by pair, the same operations as the numpy distances: every kind of obstacle, a
    capsule of zero length, a link of zero length, one configuration and many."""
    model = IIWA14
    rng = np.random.default_rng(12)
    points = forward_kinematics(model, rng.uniform(-2.0, 2.0, (200, 7))).points_m
    points[0, 3] = points[0, 2]  # a forearm of zero length
    obstacles = random_obstacles(rng, rotated)
    fast = link_clearances(model, points, obstacles, kernels=KERNELS)
    slow = link_clearances(model, points, obstacles)
    assert fast.shape == slow.shape == (200, 4, obstacles.count)
    np.testing.assert_array_equal(fast, slow)
    for i in (0, 3):
        one = link_clearances(model, points[i], obstacles, kernels=KERNELS)
        np.testing.assert_array_equal(one, link_clearances(model, points[i], obstacles))
    keep = np.arange(obstacles.count) % 3 == 1
    np.testing.assert_array_equal(
        link_clearances(model, points, obstacles.select(keep), kernels=KERNELS), slow[..., keep]
    )
    assert link_clearances(model, points, Obstacles.make(), kernels=KERNELS).shape == (200, 4, 0)
