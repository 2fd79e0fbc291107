"""The kinematics and distances as they were before issue 17's speed work: the reference.

Kept, unchanged but for names, for two jobs: the tests check the fast code in
:mod:`nfdrive.kinematics.arm` and :mod:`nfdrive.kinematics.geometry` against it (same results
within a few units in the last place, ``tests/test_arm_kinematics.py``), and ``nfdrive bench``
and ``tools/bench_arm.py`` time it beside the fast code, in the same run, for the ratios of
``docs/performance.md``. The straightforward form: one rotation matrix per joint and their
products, Rodrigues' formula for the arm angle, einsum for the box frames. Nothing else uses it.
"""

from __future__ import annotations

import numpy as np

from nfdrive.interfaces import FloatArray
from nfdrive.kinematics.arm import ArmModel, ArmPose, IKSolution, IntArray, within_limits
from nfdrive.kinematics.geometry import LINK_NAMES, Obstacles

_EPS = 1e-12


def _rz(q: FloatArray) -> FloatArray:
    c, s = np.cos(q), np.sin(q)
    out = np.zeros((*q.shape, 3, 3))
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    out[..., 2, 2] = 1.0
    return out


def _ry(q: FloatArray) -> FloatArray:
    c, s = np.cos(q), np.sin(q)
    out = np.zeros((*q.shape, 3, 3))
    out[..., 0, 0] = c
    out[..., 0, 2] = s
    out[..., 2, 0] = -s
    out[..., 2, 2] = c
    out[..., 1, 1] = 1.0
    return out


def _reference_shoulder(
    model: ArmModel, shoulder_wrist: FloatArray, elbow_sign: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The elbow angle and the reference shoulder frame ``Rz(q1r) Ry(q2r)`` (``q3 = 0``).

    Returns ``(q4, cos q4 before clipping, M0)``; ``|cos q4| > 1`` means out of reach.
    """
    dse, dew = model.d_se_m, model.d_ew_m
    x, y, z = shoulder_wrist[..., 0], shoulder_wrist[..., 1], shoulder_wrist[..., 2]
    length2 = x * x + y * y + z * z
    c4_raw = (length2 - dse * dse - dew * dew) / (2.0 * dse * dew)
    c4 = np.clip(c4_raw, -1.0, 1.0)
    s4 = elbow_sign * np.sqrt(1.0 - c4 * c4)
    q4 = np.arctan2(s4, c4)
    # With q3 = 0 the wrist is at S + Rz(q1) Ry(q2) v, v = (-d_ew s4, 0, d_se + d_ew c4).
    q1r = np.arctan2(y, x)
    q2r = np.arctan2(np.hypot(x, y), z) - np.arctan2(-dew * s4, dse + dew * c4)
    m0: FloatArray = _rz(q1r) @ _ry(q2r)
    return q4, c4_raw, m0


def _zyz(m: FloatArray, sign: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """ZYZ Euler angles of ``m = Rz(a) Ry(b) Rz(c)`` with ``sign(b) = sign``."""
    b = np.arctan2(sign * np.hypot(m[..., 0, 2], m[..., 1, 2]), m[..., 2, 2])
    a = np.arctan2(sign * m[..., 1, 2], sign * m[..., 0, 2])
    c = np.arctan2(sign * m[..., 2, 1], -sign * m[..., 2, 0])
    return a, b, c


def _axis_angle_matrix(axis: FloatArray, angle: FloatArray) -> FloatArray:
    """Rodrigues: rotation by ``angle`` about unit ``axis``."""
    c, s = np.cos(angle)[..., None, None], np.sin(angle)[..., None, None]
    ux, uy, uz = axis[..., 0], axis[..., 1], axis[..., 2]
    cross = np.zeros((*axis.shape[:-1], 3, 3))
    cross[..., 0, 1] = -uz
    cross[..., 0, 2] = uy
    cross[..., 1, 0] = uz
    cross[..., 1, 2] = -ux
    cross[..., 2, 0] = -uy
    cross[..., 2, 1] = ux
    outer = axis[..., :, None] * axis[..., None, :]
    eye = np.eye(3)
    out: FloatArray = c * eye + s * cross + (1.0 - c) * outer
    return out


def reference_forward_kinematics(
    model: ArmModel, joints: FloatArray, *, kernels: object = None
) -> ArmPose:
    """Flange pose, arm angle and link points of configurations ``(..., 7)``. ``kernels`` is
    accepted and ignored (the reference has no compiled path), so that it can stand in for
    :func:`nfdrive.kinematics.forward_kinematics`; likewise below."""
    del kernels
    q = np.asarray(joints, dtype=np.float64)
    shoulder_frame = _rz(q[..., 0]) @ _ry(q[..., 1]) @ _rz(q[..., 2])
    forearm_frame = shoulder_frame @ _ry(-q[..., 3])
    flange_frame = forearm_frame @ _rz(q[..., 4]) @ _ry(q[..., 5]) @ _rz(q[..., 6])
    shoulder = np.broadcast_to(model.shoulder_m, (*q.shape[:-1], 3))
    elbow = shoulder + model.d_se_m * shoulder_frame[..., :, 2]
    wrist = elbow + model.d_ew_m * forearm_frame[..., :, 2]
    flange = wrist + model.d_wf_m * flange_frame[..., :, 2]
    base = np.zeros_like(shoulder)
    points = np.stack([base, shoulder, elbow, wrist, flange], axis=-2)

    # The arm angle is the rotation about the shoulder-wrist axis that takes the reference
    # shoulder frame to the actual one; defined even with a straight elbow.
    sw = wrist - shoulder
    axis = sw / np.linalg.norm(sw, axis=-1, keepdims=True)
    elbow_sign = np.where(q[..., 3] < 0.0, -1.0, 1.0)
    _, _, m0 = _reference_shoulder(model, sw, elbow_sign)
    rot = shoulder_frame @ np.swapaxes(m0, -1, -2)
    skew = np.stack(
        [
            rot[..., 2, 1] - rot[..., 1, 2],
            rot[..., 0, 2] - rot[..., 2, 0],
            rot[..., 1, 0] - rot[..., 0, 1],
        ],
        axis=-1,
    )
    sin_psi = 0.5 * np.sum(skew * axis, axis=-1)
    cos_psi = 0.5 * (np.trace(rot, axis1=-2, axis2=-1) - 1.0)
    return ArmPose(flange, flange_frame, np.arctan2(sin_psi, cos_psi), points)


def reference_inverse_kinematics(
    model: ArmModel,
    position_m: FloatArray,
    rotation: FloatArray,
    arm_angle_rad: FloatArray | float,
    branch: IntArray | tuple[int, int, int],
    *,
    kernels: object = None,
) -> IKSolution:
    """:func:`nfdrive.kinematics.inverse_kinematics` as it was: Rodrigues' turn times the
    reference frame, then the ZYZ angles of both spherical joints."""
    del kernels
    p = np.asarray(position_m, dtype=np.float64)
    r = np.asarray(rotation, dtype=np.float64)
    psi = np.asarray(arm_angle_rad, dtype=np.float64)
    signs = np.asarray(branch).astype(np.float64)
    g2, g4, g6 = signs[..., 0], signs[..., 1], signs[..., 2]

    wrist = p - model.d_wf_m * r[..., :, 2]
    sw = wrist - model.shoulder_m
    length = np.linalg.norm(sw, axis=-1)
    q4, c4_raw, m0 = _reference_shoulder(model, sw, g4)
    # A wrist on the shoulder (length 0) has no axis: treat it as out of reach.
    reachable = (np.abs(c4_raw) <= 1.0 + 1e-12) & (length > 1e-9)
    axis = sw / np.maximum(length, 1e-12)[..., None]
    shoulder_frame = _axis_angle_matrix(axis, psi) @ m0
    q1, q2, q3 = _zyz(shoulder_frame, g2)
    forearm_frame = shoulder_frame @ _ry(-q4)
    q5, q6, q7 = _zyz(np.swapaxes(forearm_frame, -1, -2) @ r, g6)
    joints = np.stack(np.broadcast_arrays(q1, q2, q3, q4, q5, q6, q7), axis=-1)
    lead = joints.shape[:-1]
    reachable = np.broadcast_to(reachable, lead)
    valid = reachable & within_limits(model, joints)
    shoulder = np.broadcast_to(model.shoulder_m, (*lead, 3))
    elbow = shoulder + model.d_se_m * np.broadcast_to(shoulder_frame[..., :, 2], (*lead, 3))
    wrist_b = np.broadcast_to(wrist, (*lead, 3))
    flange = np.broadcast_to(p, (*lead, 3))
    points = np.stack([np.zeros_like(shoulder), shoulder, elbow, wrist_b, flange], axis=-2)
    return IKSolution(joints, reachable, valid, points)


def _dot(x: FloatArray, y: FloatArray) -> FloatArray:
    """Dot products over the last axis; faster than a reduction over an axis of length 3."""
    out: FloatArray = x[..., 0] * y[..., 0] + x[..., 1] * y[..., 1] + x[..., 2] * y[..., 2]
    return out


def _point_segment_distance(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance from points ``p`` to segments ``a-b`` (broadcast over leading axes)."""
    d = b - a
    length2 = _dot(d, d)
    t = np.clip(_dot(p - a, d) / np.maximum(length2, _EPS), 0.0, 1.0)
    gap = a + t[..., None] * d - p
    out: FloatArray = np.sqrt(_dot(gap, gap))
    return out


def _segment_segment_distance(
    p0: FloatArray, p1: FloatArray, q0: FloatArray, q1: FloatArray
) -> FloatArray:
    """:func:`nfdrive.kinematics.segment_segment_distance` as it was."""
    u = p1 - p0
    v = q1 - q0
    w = p0 - q0
    a = _dot(u, u)
    b = _dot(u, v)
    c = _dot(v, v)
    d = _dot(u, w)
    e = _dot(v, w)
    denom = a * c - b * b
    safe_a = np.maximum(a, _EPS)
    safe_c = np.maximum(c, _EPS)
    # Parallel segments: any s is optimal for some t, take s = 0; a point q: project p on it.
    fallback = np.where(c > _EPS, 0.0, -d / safe_a)
    general = denom > _EPS * np.maximum(a * c, _EPS)
    s = np.where(general, (b * e - c * d) / np.maximum(denom, _EPS), fallback)
    s = np.clip(s, 0.0, 1.0)
    t = (b * s + e) / safe_c
    t_clamped = np.clip(t, 0.0, 1.0)
    s = np.where(t == t_clamped, s, np.clip((b * t_clamped - d) / safe_a, 0.0, 1.0))
    s = np.where(a > _EPS, s, 0.0)
    t = np.where(c > _EPS, t_clamped, 0.0)
    gap = w + s[..., None] * u - t[..., None] * v
    out: FloatArray = np.sqrt(_dot(gap, gap))
    return out


def _segment_box_distance(
    a: FloatArray, b: FloatArray, centre: FloatArray, half: FloatArray, rotation: FloatArray
) -> FloatArray:
    """:func:`nfdrive.kinematics.segment_box_distance` as it was: the 15 candidate points
    of every segment, coordinate-major, with einsum for the box frame."""
    rt = np.swapaxes(rotation, -1, -2)
    la_full = np.einsum("...ij,...j->...i", rt, a - centre)
    lead = la_full.shape[:-1]
    # Coordinate-major (3, P) arrays: numpy's inner loops then run over P, not over 3.
    la = np.moveaxis(la_full, -1, 0).reshape(3, -1)
    d_full = np.einsum("...ij,...j->...i", rt, b - a)
    d = np.moveaxis(np.broadcast_to(d_full, la_full.shape), -1, 0).reshape(3, -1)
    h = np.moveaxis(np.broadcast_to(half, la_full.shape), -1, 0).reshape(3, -1)
    knots = np.empty((8, la.shape[1]))
    with np.errstate(divide="ignore", invalid="ignore"):
        np.divide(-h - la, d, out=knots[0:3])
        np.divide(h - la, d, out=knots[3:6])
    knots[6] = 0.0
    knots[7] = 1.0
    np.nan_to_num(knots, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
    np.clip(knots, 0.0, 1.0, out=knots)
    knots.sort(axis=0)
    lo, hi = knots[:-1], knots[1:]  # (7, P)
    mid_t = 0.5 * (lo + hi)
    num = np.zeros_like(lo)
    den = np.zeros_like(lo)
    for k in range(3):
        mid = la[k] + mid_t * d[k]
        active = np.abs(mid) > h[k]
        # On an active axis the nearest face is the one on the midpoint's side.
        gap = (la[k] - np.copysign(h[k], mid)) * active
        num += gap * d[k]
        den += (d[k] * d[k]) * active
    with np.errstate(divide="ignore", invalid="ignore"):
        stationary = np.where(den > _EPS, np.clip(-num / den, lo, hi), lo)
    t = np.concatenate([knots, stationary], axis=0)  # (15, P)
    dist2 = np.zeros_like(t)
    for k in range(3):
        excess = np.abs(la[k] + t * d[k]) - h[k]
        np.maximum(excess, 0.0, out=excess)
        dist2 += excess * excess
    out: FloatArray = np.sqrt(dist2.min(axis=0))
    return out.reshape(lead)


def _link_capsules(
    model: ArmModel, points_m: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(..., 4, 3)`` start and end points and ``(4,)`` radii of the arm's link capsules."""
    return points_m[..., :-1, :], points_m[..., 1:, :], np.asarray(model.link_radii_m)


def reference_link_clearances(
    model: ArmModel, points_m: FloatArray, obstacles: Obstacles, *, kernels: object = None
) -> FloatArray:
    """``(..., 4, M)``: clearance of every link to every obstacle (spheres, capsules, boxes)."""
    del kernels
    a, b, radii = _link_capsules(model, points_m)
    a = a[..., :, None, :]
    b = b[..., :, None, :]
    parts: list[FloatArray] = []
    if obstacles.spheres.shape[0]:
        s = obstacles.spheres
        parts.append(_point_segment_distance(s[:, :3], a, b) - s[:, 3] - radii[:, None])
    if obstacles.capsules.shape[0]:
        c = obstacles.capsules
        dist = _segment_segment_distance(a, b, c[:, :3], c[:, 3:6])
        parts.append(dist - c[:, 6] - radii[:, None])
    if obstacles.box_centres.shape[0]:
        dist = _segment_box_distance(
            a,
            b,
            obstacles.box_centres,
            obstacles.box_half_extents,
            obstacles.box_rotations,
        )
        parts.append(dist - radii[:, None])
    if not parts:
        return np.full((*points_m.shape[:-2], len(LINK_NAMES), 0), np.inf)
    return np.concatenate(parts, axis=-1)
