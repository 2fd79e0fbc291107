"""Eq. 12-16: time-to-contact, and the two-neuron codebook of the arm angle.

A virtual step of the end effector along direction ``r_i`` at speed ``v`` for ``dt`` (eq. 12)
changes the arm's minimum distance from ``d0`` to ``d_i``; extrapolating linearly (eq. 13), the
contact comes after (eq. 14)::

    t_i = d0 dt / (d0 - d_i)

and never (``inf``) when the distance does not shrink. Eq. 16 blocks a direction whose contact
comes before the target would be reached, ``t_target = |r_target| / v`` (eq. 15).

Already in contact (``d0 <= 0``) eq. 14 gives a time <= 0 for approaching directions: they are
blocked (time 0) and only directions that do not shrink the distance stay free.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from nfdrive.interfaces import FloatArray, require


def time_to_contact(
    d0: FloatArray | float, d_step: FloatArray, dt_s: float, out: FloatArray | None = None
) -> FloatArray:
    """Eq. 14, elementwise (``d0`` broadcasts against ``d_step``): seconds, ``inf`` if never."""
    require(dt_s > 0.0, "dt_s", "a positive time in seconds", dt_s)
    d0_arr = np.asarray(d0, dtype=np.float64)
    closing = d0_arr - d_step
    if out is None:
        out = np.empty(closing.shape)
    # Never where the distance does not shrink or shrinks by an infinite amount; divided only
    # elsewhere, so no division by zero (NaN stays NaN).
    out.fill(np.inf)
    never = closing <= 0.0
    never |= closing == np.inf
    np.divide(np.maximum(d0_arr, 0.0) * dt_s, closing, out=out, where=~never)
    return out


def target_time(distance_m: float, speed_mps: float) -> float:
    """Eq. 15: ``t_target = |r_target| / v``."""
    require(speed_mps > 0.0, "speed_mps", "a positive speed", speed_mps)
    return distance_m / speed_mps


def contact_blocked(contact_s: FloatArray, target_s: float) -> npt.NDArray[np.bool_]:
    """Eq. 16's ``theta``: true where the contact comes before the target."""
    blocked: npt.NDArray[np.bool_] = contact_s < target_s
    return blocked


def pair_codebook() -> FloatArray:
    """``(2, 1)``: the arm angle's two movement directions, increase (+1) and decrease (-1)."""
    return np.array([[1.0], [-1.0]])


#: The measure one of the two neurons stands for: the "sphere" S^0 has two points.
PAIR_SHARE = 1.0
