"""Eq. 6-8: the stimulus that encodes the target and the obstacles."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from nfdrive.interfaces import FloatArray


def target_stimulus(
    codebook: FloatArray, target: FloatArray, gain: float, out: FloatArray | None = None
) -> FloatArray:
    """Eq. 6: ``s'_i = C'/2 * (r_target . r_i / |r_target| + 1)``, in [0, C'].

    ``target`` is the vector from the robot to the target in the codebook's frame. At the
    target itself (zero vector) every direction is equally good: ``C'/2`` everywhere.
    """
    if out is None:
        out = np.empty(codebook.shape[0])
    # np.linalg.norm's own sum for one vector (a dot product, then the root), without its cost.
    norm = math.sqrt(float(target.dot(target)))
    if norm == 0.0:
        out.fill(0.5 * gain)
        return out
    np.matmul(codebook, target / norm, out=out)
    out += 1.0
    out *= 0.5 * gain
    return out


def apply_obstacles(
    target_term: FloatArray,
    blocked: npt.NDArray[np.bool_],
    obstacle_level: float,
    out: FloatArray | None = None,
) -> FloatArray:
    """Eq. 7-8 (and eq. 16): ``s_i = s'_i (1 - theta_i) + s'' theta_i``.

    ``blocked`` is ``theta``: true where an obstacle (or a contact in time) is closer than the
    threshold; ``obstacle_level`` is ``s''`` (negative).
    """
    if out is None:
        out = np.empty_like(target_term)
    np.copyto(out, target_term)
    out[blocked] = obstacle_level
    return out
