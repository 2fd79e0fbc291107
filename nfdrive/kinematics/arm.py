"""A 7-DOF spherical-revolute-spherical arm: forward and closed-form inverse kinematics.

The chain is the KUKA LBR iiwa's (its URDF joint axes are z, y, z, -y, z, y, z), in the
standard Denavit-Hartenberg form with every link offset ``a_i = 0``:

    R_07 = Rz(q1) Ry(q2) Rz(q3) Ry(-q4) Rz(q5) Ry(q6) Rz(q7)

The shoulder S sits ``d_bs`` above the base on the z axis; the elbow is ``d_se`` along the
upper arm, the wrist ``d_ew`` further along the forearm and the flange ``d_wf`` beyond the wrist
along the flange's z axis. At ``q = 0`` the arm stands straight up.

Inverse kinematics follows the arm-angle formulation for SRS arms (Shimizu et al. 2008): the
wrist point fixes the elbow angle ``q4`` up to its sign; the *reference* shoulder frame is the
one with ``q3 = 0``, whose elbow lies in the vertical plane through shoulder and wrist; the arm
angle ``psi`` rotates that frame about the shoulder-wrist axis. Both spherical joints are then
ZYZ Euler angles of known matrices. A configuration branch is the sign of ``q2``, ``q4`` and
``q6`` (eight branches); within a branch the solution is unique.

Singular where the shoulder-wrist axis is vertical (the reference plane is undefined) and where
``q2``, ``q4`` or ``q6`` is zero (two axes align). Everything is vectorised: leading axes of the
inputs broadcast against each other.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from nfdrive.compiled import Kernels
from nfdrive.interfaces import FloatArray, require

IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

JOINTS = 7


def _deg(values: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(math.radians(v) for v in values)


@dataclass(frozen=True, slots=True)
class ArmModel:
    """Lengths, joint limits and link radii of an SRS arm."""

    name: str
    #: Base to shoulder, shoulder to elbow, elbow to wrist, wrist to flange, m.
    d_bs_m: float
    d_se_m: float
    d_ew_m: float
    d_wf_m: float
    #: Symmetric position limits ``|q_j| <= limit``, radians.
    limits_rad: tuple[float, ...]
    #: Velocity limits, rad/s.
    max_velocity_radps: tuple[float, ...]
    #: Capsule radii of the base column, upper arm, forearm and hand, m.
    link_radii_m: tuple[float, float, float, float] = (0.09, 0.075, 0.07, 0.06)
    _limits: FloatArray = field(init=False, repr=False, compare=False)
    _velocity_limits: FloatArray = field(init=False, repr=False, compare=False)
    _shoulder: FloatArray = field(init=False, repr=False, compare=False)
    #: Base and shoulder points, flattened.
    _base_points: FloatArray = field(init=False, repr=False, compare=False)
    #: ``d_bs_m, d_se_m, d_ew_m, d_wf_m`` (for the compiled kinematics).
    _lengths: FloatArray = field(init=False, repr=False, compare=False)
    _capsule_radii: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("d_bs_m", "d_se_m", "d_ew_m", "d_wf_m"):
            value = getattr(self, name)
            require(value > 0.0 and math.isfinite(value), name, "a positive length", value)
        require(len(self.limits_rad) == JOINTS, "limits_rad", "7 limits", self.limits_rad)
        require(
            all(0.0 < v <= math.pi for v in self.limits_rad),
            "limits_rad",
            "limits in (0, pi]",
            self.limits_rad,
        )
        require(
            len(self.max_velocity_radps) == JOINTS and all(v > 0 for v in self.max_velocity_radps),
            "max_velocity_radps",
            "7 positive speeds",
            self.max_velocity_radps,
        )
        require(all(r >= 0 for r in self.link_radii_m), "link_radii_m", ">= 0", self.link_radii_m)
        # The arrays the kinematics use on every call, built once, read-only.
        for name, values in (
            ("_limits", self.limits_rad),
            ("_velocity_limits", self.max_velocity_radps),
            ("_shoulder", (0.0, 0.0, self.d_bs_m)),
            ("_base_points", (0.0, 0.0, 0.0, 0.0, 0.0, self.d_bs_m)),
            ("_lengths", (self.d_bs_m, self.d_se_m, self.d_ew_m, self.d_wf_m)),
            ("_capsule_radii", self.link_radii_m),
        ):
            array = np.array(values, dtype=np.float64)
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    @property
    def limits(self) -> FloatArray:
        """``(7,)`` position limits, rad (read-only)."""
        return self._limits

    @property
    def velocity_limits(self) -> FloatArray:
        """``(7,)`` velocity limits, rad/s (read-only)."""
        return self._velocity_limits

    @property
    def shoulder_m(self) -> FloatArray:
        """The shoulder point in the base frame (read-only)."""
        return self._shoulder

    @property
    def capsule_radii_m(self) -> FloatArray:
        """``(4,)`` the link capsules' radii, ``link_radii_m`` as an array (read-only)."""
        return self._capsule_radii

    @property
    def reach_m(self) -> float:
        """Largest shoulder-wrist distance."""
        return self.d_se_m + self.d_ew_m


_IIWA_LIMITS_DEG = (170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0)

#: KUKA LBR iiwa 14 R820 (data sheet lengths and axis limits).
IIWA14 = ArmModel(
    name="iiwa14",
    d_bs_m=0.360,
    d_se_m=0.420,
    d_ew_m=0.400,
    d_wf_m=0.126,
    limits_rad=_deg(_IIWA_LIMITS_DEG),
    max_velocity_radps=_deg((85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0)),
)

#: KUKA LBR iiwa 7 R800.
IIWA7 = ArmModel(
    name="iiwa7",
    d_bs_m=0.340,
    d_se_m=0.400,
    d_ew_m=0.400,
    d_wf_m=0.126,
    limits_rad=_deg(_IIWA_LIMITS_DEG),
    max_velocity_radps=_deg((98.0, 98.0, 100.0, 130.0, 140.0, 180.0, 180.0)),
)

ARM_MODELS: dict[str, ArmModel] = {m.name: m for m in (IIWA14, IIWA7)}


def all_branches() -> IntArray:
    """``(8, 3)``: every sign combination of ``(q2, q4, q6)``."""
    signs = np.array([1, -1], dtype=np.int64)
    return np.stack(np.meshgrid(signs, signs, signs, indexing="ij"), axis=-1).reshape(8, 3)


def branch_of(joints: FloatArray) -> IntArray:
    """``(..., 3)``: the branch (signs of q2, q4, q6) of configurations; zero counts as +."""
    return np.where(joints[..., [1, 3, 5]] < 0.0, -1, 1).astype(np.int64)


class _Elementwise(NamedTuple):
    """The elementwise functions the closed forms below are written in.

    The same closed form runs on Python floats for one configuration or pose (no numpy call
    per operation, which is what small-array code spends its time on) and on numpy arrays for
    many at once (one call per operation, whatever their number).
    """

    cos: Callable[[Any], Any]
    sin: Callable[[Any], Any]
    atan2: Callable[[Any, Any], Any]
    sqrt: Callable[[Any], Any]
    minimum: Callable[[Any, Any], Any]
    maximum: Callable[[Any, Any], Any]


_FLOATS = _Elementwise(math.cos, math.sin, math.atan2, math.sqrt, min, max)
_ARRAYS = _Elementwise(np.cos, np.sin, np.arctan2, np.sqrt, np.minimum, np.maximum)


def _components(values: FloatArray, core: int) -> list[Any]:
    """The entries of ``values``' last ``core`` axes: floats for a single one, else arrays."""
    if values.ndim == core:
        out: list[Any] = values.ravel().tolist()
        return out
    flat = values.reshape(*values.shape[: values.ndim - core], -1)
    return list(flat.transpose(flat.ndim - 1, *range(flat.ndim - 1)))


def _stack(components: Sequence[Any], lead: tuple[int, ...]) -> FloatArray:
    """``(*lead, len(components))``, a new array: the inverse of :func:`_components`."""
    if not lead:
        return np.array(components, dtype=np.float64)
    if all(isinstance(c, np.ndarray) and c.shape == lead for c in components):
        stacked = np.array(components)
        return np.ascontiguousarray(stacked.transpose(*range(1, stacked.ndim), 0))
    stacked = np.stack(np.broadcast_arrays(*components), axis=-1)
    shape = (*lead, len(components))
    return stacked if stacked.shape == shape else np.broadcast_to(stacked, shape).copy()


def _link_points(model: ArmModel, points: Sequence[Any], lead: tuple[int, ...]) -> FloatArray:
    """``(*lead, 5, 3)``: base and shoulder, then the other points' components in order."""
    if not lead:
        return np.array((*model._base_points.tolist(), *points)).reshape(5, 3)
    flat = np.empty((*lead, 15))
    flat[..., :6] = model._base_points
    flat[..., 6:] = _stack(points, lead)
    return flat.reshape(*lead, 5, 3)


def _broadcast_shapes(*shapes: tuple[int, ...]) -> tuple[int, ...]:
    """``np.broadcast_shapes``, without its cost when at most one shape is not ``()``."""
    given = [s for s in shapes if s]
    if len(given) <= 1:
        return given[0] if given else ()
    return np.broadcast_shapes(*given)


@dataclass(frozen=True, slots=True)
class ArmPose:
    """Forward kinematics of configurations ``(..., 7)``."""

    #: ``(..., 3)`` flange position, m.
    position_m: FloatArray
    #: ``(..., 3, 3)`` flange orientation (columns are its axes in the base frame).
    rotation: FloatArray
    #: ``(...,)`` arm angle, rad.
    arm_angle_rad: FloatArray
    #: ``(..., 5, 3)`` base, shoulder, elbow, wrist and flange points: the links' axes.
    points_m: FloatArray = field(repr=False)


def _zyz(c: Sequence[Any], s: Sequence[Any]) -> tuple[Any, ...]:
    """``Rz(a) Ry(b) Rz(c)`` row by row, from the cosines and sines of ``a, b, c``."""
    ca, cb, cc = c
    sa, sb, sc = s
    ca_cb, sa_cb = ca * cb, sa * cb
    return (
        *(ca_cb * cc - sa * sc, -ca_cb * sc - sa * cc, ca * sb),
        *(sa_cb * cc + ca * sc, ca * cc - sa_cb * sc, sa * sb),
        *(-sb * cc, sb * sc, cb),
    )


def _forward(
    f: _Elementwise, model: ArmModel, c: Sequence[Any], s: Sequence[Any]
) -> tuple[tuple[Any, ...], tuple[Any, ...], Any]:
    """The closed form of the chain: flange rotation (row by row), elbow, wrist and flange
    points, and the arm angle, from the joints' cosines ``c`` and sines ``s``."""
    dse, dew, dwf = model.d_se_m, model.d_ew_m, model.d_wf_m
    s00, s01, s02, s10, s11, s12, s20, s21, s22 = _zyz(c[:3], s[:3])
    # The forearm frame S Ry(-q4); its y axis is the shoulder frame's.
    c4, s4 = c[3], s[3]
    f00, f02 = s00 * c4 + s02 * s4, s02 * c4 - s00 * s4
    f10, f12 = s10 * c4 + s12 * s4, s12 * c4 - s10 * s4
    f20, f22 = s20 * c4 + s22 * s4, s22 * c4 - s20 * s4
    w00, w01, w02, w10, w11, w12, w20, w21, w22 = _zyz(c[4:], s[4:])
    rotation = (
        *(f00 * w00 + s01 * w10 + f02 * w20, f00 * w01 + s01 * w11 + f02 * w21),
        f00 * w02 + s01 * w12 + f02 * w22,
        *(f10 * w00 + s11 * w10 + f12 * w20, f10 * w01 + s11 * w11 + f12 * w21),
        f10 * w02 + s11 * w12 + f12 * w22,
        *(f20 * w00 + s21 * w10 + f22 * w20, f20 * w01 + s21 * w11 + f22 * w21),
        f20 * w02 + s21 * w12 + f22 * w22,
    )
    # Shoulder to wrist, and the points.
    ex, ey, ez = dse * s02, dse * s12, dse * s22
    x, y, z = ex + dew * f02, ey + dew * f12, ez + dew * f22
    height = model.d_bs_m
    points = (
        *(ex, ey, height + ez),
        *(x, y, height + z),
        *(x + dwf * rotation[2], y + dwf * rotation[5], height + z + dwf * rotation[8]),
    )
    # The arm angle turns the reference elbow axis v = Rz(q1r) (0, 1, 0) (the shoulder frame
    # with q3 = 0 has its y axis there, whatever q2) into the actual one, e = S (0, 1, 0),
    # about the shoulder-wrist axis a: cos psi = v.e, sin psi = a.(v x e). Defined with a
    # straight elbow too; q1r = atan2(y, x) as in the inverse kinematics, vertical axis included.
    q1r = f.atan2(y, x)
    cr, sr = f.cos(q1r), f.sin(q1r)
    cos_psi = cr * s11 - sr * s01
    length = f.sqrt(x * x + y * y + z * z)
    sin_psi = (x * cr + y * sr) * s21 - z * (cr * s01 + sr * s11)
    return rotation, points, f.atan2(sin_psi, length * cos_psi)


def forward_kinematics(
    model: ArmModel, joints: FloatArray, *, kernels: Kernels | None = None
) -> ArmPose:
    """Flange pose, arm angle and link points of configurations ``(..., 7)``.

    One closed form for the whole chain (the products of the seven joint rotations written
    out): for one configuration it runs on floats, for many on arrays of every configuration.
    With ``kernels`` (:func:`nfdrive.compiled.kernels`) one configuration is computed by the
    same closed form compiled, with the same result.
    """
    q = np.asarray(joints, dtype=np.float64)
    lead = q.shape[:-1]
    if kernels is not None and q.shape == (JOINTS,):
        flange = np.empty((3, 3))
        link_points = np.empty((5, 3))
        angle = kernels.forward_kinematics(
            model._lengths, model._base_points, q, flange, link_points
        )
        return ArmPose(link_points[4].copy(), flange, np.asarray(angle), link_points)
    f = _ARRAYS if lead else _FLOATS
    rotation, points, psi = _forward(f, model, _components(np.cos(q), 1), _components(np.sin(q), 1))
    out = _link_points(model, points, lead)
    return ArmPose(
        out[..., 4, :].copy(), _stack(rotation, lead).reshape(*lead, 3, 3), np.asarray(psi), out
    )


@dataclass(frozen=True, slots=True)
class IKSolution:
    """Closed-form inverse kinematics of many poses at once."""

    #: ``(..., 7)`` joint angles (meaningless where not ``reachable``).
    joints: FloatArray
    #: ``(...,)`` the wrist point is within reach of shoulder and elbow.
    reachable: BoolArray
    #: ``(...,)`` reachable and every joint inside its limits.
    valid: BoolArray
    #: ``(..., 5, 3)`` base, shoulder, elbow, wrist and flange points of the solutions.
    points_m: FloatArray = field(repr=False)


def _zyz_angles(f: _Elementwise, m: Sequence[Any], sign: Any) -> tuple[Any, Any, Any]:
    """ZYZ Euler angles ``(a, b, c)`` of ``Rz(a) Ry(b) Rz(c)`` with ``sign(b) = sign``, from
    the entries m02, m12, m22, m20, m21."""
    m02, m12, m22, m20, m21 = m
    b = f.atan2(sign * f.sqrt(m02 * m02 + m12 * m12), m22)
    return f.atan2(sign * m12, sign * m02), b, f.atan2(sign * m21, -sign * m20)


def _inverse(
    f: _Elementwise,
    model: ArmModel,
    p: Sequence[Any],
    r: Sequence[Any],
    psi: Any,
    signs: Sequence[Any],
) -> tuple[tuple[Any, ...], tuple[Any, ...], Any]:
    """The closed form of the inverse kinematics: joints, elbow and wrist, reachability.

    The shoulder frame is ``A Rz(psi) Ry(-beta)``, ``A = Rz(q1r) Ry(theta)`` pointing its z
    axis along the shoulder-wrist axis (``Rz(q1r) Ry(theta - beta)`` is the reference frame
    with ``q3 = 0``, ``A Rz(psi) A^T`` the turn by the arm angle about that axis), and the
    forearm frame ``A Rz(psi) Ry(gamma)``, ``gamma = -beta - q4``.
    """
    dse, dew, dwf = model.d_se_m, model.d_ew_m, model.d_wf_m
    g2, g4, g6 = signs
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    wx, wy, wz = p[0] - dwf * r02, p[1] - dwf * r12, p[2] - dwf * r22
    x, y, z = wx, wy, wz - model.d_bs_m
    rho2 = x * x + y * y
    length = f.sqrt(rho2 + z * z)
    c4_raw = (rho2 + z * z - dse * dse - dew * dew) / (2.0 * dse * dew)
    c4 = f.minimum(f.maximum(c4_raw, -1.0), 1.0)
    s4 = g4 * f.sqrt(1.0 - c4 * c4)
    q4 = f.atan2(s4, c4)
    q1r, theta = f.atan2(y, x), f.atan2(f.sqrt(rho2), z)
    # With q3 = 0 the wrist is at S + Rz(q1r) Ry(theta - beta) (0, 0, |SW|).
    beta = f.atan2(-dew * s4, dse + dew * c4)
    gamma = -beta - q4
    c1, s1, ct, st = f.cos(q1r), f.sin(q1r), f.cos(theta), f.sin(theta)
    cp, sp, cb, sb = f.cos(psi), f.sin(psi), f.cos(beta), f.sin(beta)
    cg, sg = f.cos(gamma), f.sin(gamma)
    a00, a02, a10, a12 = c1 * ct, c1 * st, s1 * ct, s1 * st  # A = Rz(q1r) Ry(theta)
    # The shoulder frame's z axis (its column 2) and bottom row give q1, q2, q3.
    t0, t1 = -cp * sb, -sp * sb
    s02 = a00 * t0 - s1 * t1 + a02 * cb
    s12 = a10 * t0 + c1 * t1 + a12 * cb
    s22 = ct * cb - st * t0
    s20 = ct * sb - st * cp * cb
    s21 = st * sp
    q1, q2, q3 = _zyz_angles(f, (s02, s12, s22, s20, s21), g2)
    # The forearm frame A G, G = Rz(psi) Ry(gamma), then the wrist's F^T R gives q5, q6, q7.
    g00, g02, g10, g12 = cp * cg, cp * sg, sp * cg, sp * sg
    f00 = a00 * g00 - s1 * g10 - a02 * sg
    f01 = -a00 * sp - s1 * cp
    f02 = a00 * g02 - s1 * g12 + a02 * cg
    f10 = a10 * g00 + c1 * g10 - a12 * sg
    f11 = -a10 * sp + c1 * cp
    f12 = a10 * g02 + c1 * g12 + a12 * cg
    f20 = -st * g00 - ct * sg
    f21 = st * sp
    f22 = -st * g02 + ct * cg
    w02 = f00 * r02 + f10 * r12 + f20 * r22
    w12 = f01 * r02 + f11 * r12 + f21 * r22
    w22 = f02 * r02 + f12 * r12 + f22 * r22
    w20 = f02 * r00 + f12 * r10 + f22 * r20
    w21 = f02 * r01 + f12 * r11 + f22 * r21
    q5, q6, q7 = _zyz_angles(f, (w02, w12, w22, w20, w21), g6)
    elbow = (dse * s02, dse * s12, model.d_bs_m + dse * s22)
    # A wrist on the shoulder (length 0) has no axis: treat it as out of reach.
    reachable = (abs(c4_raw) <= 1.0 + 1e-12) & (length > 1e-9)
    return (q1, q2, q3, q4, q5, q6, q7), (*elbow, wx, wy, wz), reachable


def inverse_kinematics(
    model: ArmModel,
    position_m: FloatArray,
    rotation: FloatArray,
    arm_angle_rad: FloatArray | float,
    branch: IntArray | tuple[int, int, int],
    *,
    kernels: Kernels | None = None,
) -> IKSolution:
    """Joints for flange poses, arm angles and branches (signs of q2, q4, q6).

    Shapes: ``position_m (..., 3)``, ``rotation (..., 3, 3)``, ``arm_angle_rad (...)``,
    ``branch (..., 3)``; leading axes broadcast. One closed form, on floats for one pose and
    on arrays for many. With ``kernels`` (:func:`nfdrive.compiled.kernels`) the poses of one
    rotation and one branch (``(3,)`` or ``(K, 3)`` positions, as many arm angles) are solved
    by the same closed form compiled, one after the other, with the same result.
    """
    p = np.asarray(position_m, dtype=np.float64)
    r = np.asarray(rotation, dtype=np.float64)
    psi = np.asarray(arm_angle_rad, dtype=np.float64)
    signs = np.asarray(branch).astype(np.float64)
    if (
        kernels is not None
        and p.ndim <= 2
        and p.shape[-1] == 3
        and r.shape == (3, 3)
        and psi.shape == p.shape[:-1]
        and signs.shape == (3,)
    ):
        return _compiled_inverse(kernels, model, p, r, psi, signs)
    lead = _broadcast_shapes(p.shape[:-1], r.shape[:-2], psi.shape, signs.shape[:-1])
    f = _ARRAYS if lead else _FLOATS
    position = _components(p, 1)
    joints, points, reachable = _inverse(
        f,
        model,
        position,
        _components(r, 2),
        psi if psi.ndim else float(psi),
        _components(signs, 1),
    )
    q = _stack(joints, lead)
    ok = np.asarray(reachable, dtype=bool)
    if ok.shape != lead:
        ok = np.broadcast_to(ok, lead)
    return IKSolution(
        q, ok, ok & within_limits(model, q), _link_points(model, (*points, *position), lead)
    )


def _compiled_inverse(
    kernels: Kernels,
    model: ArmModel,
    p: FloatArray,
    r: FloatArray,
    psi: FloatArray,
    signs: FloatArray,
) -> IKSolution:
    """:func:`inverse_kinematics` by the compiled kernel (see there)."""
    positions = p.reshape(-1, 3)
    count = positions.shape[0]
    joints = np.empty((count, JOINTS))
    points = np.empty((count, 5, 3))
    reachable = np.empty(count, dtype=np.bool_)
    valid = np.empty(count, dtype=np.bool_)
    kernels.inverse_kinematics(
        model._lengths,
        model._base_points,
        model.limits,
        positions,
        r,
        psi.reshape(count),
        signs,
        joints,
        points,
        reachable,
        valid,
    )
    if p.ndim == 1:
        return IKSolution(joints[0], reachable.reshape(()), valid[0], points[0])
    return IKSolution(joints, reachable, valid, points)


def within_limits(model: ArmModel, joints: FloatArray) -> BoolArray:
    """``(...,)``: every joint of each configuration inside its position limits."""
    inside: BoolArray = np.logical_and.reduce(np.abs(joints) <= model.limits, axis=-1)
    return inside


def random_configurations(
    model: ArmModel, n: int, rng: np.random.Generator, margin_rad: float = 0.0
) -> FloatArray:
    """``(n, 7)`` uniform configurations inside the limits shrunk by ``margin_rad``."""
    limits = model.limits - margin_rad
    out: FloatArray = rng.uniform(-limits, limits, size=(n, JOINTS))
    return out
