"""Eq. 4-5: the interaction kernel, and the fast way to apply it on a uniform circle.

The kernel is built from angular distances between codebook vectors, so it is periodic on the
circle and rotation-invariant on the sphere by construction. Each weight is multiplied by the
share of the direction space one neuron covers (``2*pi/N`` on a circle, ``4*pi/N`` on a sphere):
the sum of eq. 3 then approximates the integral of eq. 1 and the same parameters give the
same peak at any N.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from nfdrive import compiled
from nfdrive.field.codebook import angular_distances
from nfdrive.interfaces import FloatArray, require


@dataclass(frozen=True, slots=True)
class KernelParams:
    """Eq. 5: ``w(delta) = k * exp(-delta^2 / gamma^2) - H0``."""

    #: k: amplitude of the local excitation.
    excitation: float
    #: gamma: width of the excitation, radians.
    width_rad: float
    #: H0: global inhibition, which lets only one peak exist.
    global_inhibition: float

    def __post_init__(self) -> None:
        require(self.excitation >= 0.0, "excitation", "a number >= 0", self.excitation)
        require(self.width_rad > 0.0, "width_rad", "a positive angle in radians", self.width_rad)
        require(
            self.global_inhibition >= 0.0,
            "global_inhibition",
            "a number >= 0",
            self.global_inhibition,
        )

    def weights(self, delta_rad: FloatArray) -> FloatArray:
        """Kernel values for angular distances ``delta_rad``."""
        return self.excitation * np.exp(-(delta_rad**2) / self.width_rad**2) - (
            self.global_inhibition
        )


class Interaction(Protocol):
    """Applies the kernel: ``out_i = sum_j w_ij * f_j``."""

    def apply(self, output: FloatArray) -> FloatArray:
        """Return the interaction term for the neurons' output ``f(u)``."""
        ...


class DenseInteraction:
    """Any codebook: a full ``N x N`` weight matrix (cost N^2 per step)."""

    def __init__(self, weights: FloatArray) -> None:
        self.weights = np.ascontiguousarray(weights, dtype=np.float64)
        self._out = np.empty(self.weights.shape[0])

    def apply(self, output: FloatArray) -> FloatArray:
        """Matrix-vector product into a preallocated buffer."""
        return np.matmul(self.weights, output, out=self._out)


def _pocketfft(n: int) -> tuple[Any, Any] | None:
    """numpy's own real-FFT gufuncs for length ``n``, or None where they are not available.

    ``np.fft.rfft`` and ``irfft`` are Python wrappers (argument checks, the normalisation
    factor, an output array) around these; on a few hundred points the wrappers cost as much
    as the transforms (``docs/performance.md``). They live in a private module of numpy >= 2,
    so they are used only after a check that they give exactly what the public functions
    give; otherwise (another numpy) the public functions are used.
    """
    try:
        umath = importlib.import_module("numpy.fft._pocketfft_umath")
        forward = umath.rfft_n_even if n % 2 == 0 else umath.rfft_n_odd
        inverse = umath.irfft
        probe = np.random.default_rng(n).random(n)
        spectrum = np.empty(n // 2 + 1, dtype=np.complex128)
        back = np.empty(n)
        forward(probe, 1.0, out=spectrum)
        inverse(spectrum, 1.0 / n, out=back)
    except (ImportError, AttributeError, TypeError, ValueError):
        return None
    same = np.array_equal(spectrum, np.fft.rfft(probe)) and np.array_equal(
        back, np.fft.irfft(spectrum, n=n)
    )
    return (forward, inverse) if same else None


@dataclass(frozen=True, slots=True)
class CompiledStepArguments:
    """A :class:`CirculantInteraction`'s buffers and transforms for ``field_step``."""

    spectrum: NDArray[np.complex128]
    kernel_hat: NDArray[np.complex128]
    lateral: FloatArray
    inverse_scale: float
    #: Addresses of the C inner loops of the forward and the inverse transform.
    forward_loop: int
    inverse_loop: int


class CirculantInteraction:
    """A uniform circle: ``w_ij`` depends on ``(j - i) mod N`` only, so the sum is a circular
    convolution, done by real FFT in O(N log N).

    The kernel's transform is computed once; each step is one forward transform, one product
    and one inverse transform, all into preallocated buffers. ``fast=False`` (or a numpy
    without the gufuncs, see :func:`_pocketfft`) calls ``np.fft`` instead, with the same
    result bit for bit.
    """

    def __init__(self, first_row: FloatArray, *, fast: bool = True) -> None:
        self.n = first_row.shape[0]
        # w is symmetric (w_0j = w_0,N-j), so correlation and convolution coincide.
        self._kernel_hat = np.fft.rfft(first_row)
        self._spectrum = np.empty(self.n // 2 + 1, dtype=np.complex128)
        self._out = np.empty(self.n)
        self._inverse_scale = 1.0 / self.n
        self._ufuncs = _pocketfft(self.n) if fast else None

    def compiled_step_arguments(self) -> CompiledStepArguments | None:
        """What ``field_step`` (:mod:`nfdrive.compiled`) needs to apply this kernel itself:
        the buffers and the addresses of the gufuncs' C loops for float64, or None where
        they are not to be had (no gufuncs, or their loops not found: see
        :func:`nfdrive.compiled.gufunc_loop`)."""
        if self._ufuncs is None:
            return None
        forward, inverse = self._ufuncs
        forward_loop = compiled.gufunc_loop(forward, (np.float64, np.float64, np.complex128))
        inverse_loop = compiled.gufunc_loop(inverse, (np.complex128, np.float64, np.float64))
        if forward_loop is None or inverse_loop is None:
            return None
        return CompiledStepArguments(
            self._spectrum,
            self._kernel_hat,
            self._out,
            self._inverse_scale,
            forward_loop,
            inverse_loop,
        )

    @property
    def uses_gufuncs(self) -> bool:
        """True when the transforms call numpy's gufuncs directly (the fast path)."""
        return self._ufuncs is not None

    def apply(self, output: FloatArray) -> FloatArray:
        """Circular convolution of the kernel with the output."""
        spectrum, out = self._spectrum, self._out
        if self._ufuncs is not None:
            forward, inverse = self._ufuncs
            forward(output, 1.0, out=spectrum)
            np.multiply(spectrum, self._kernel_hat, out=spectrum)
            inverse(spectrum, self._inverse_scale, out=out)
            return out
        # np.fft's own arrays: its out= arguments are numpy >= 2 only.
        np.multiply(np.fft.rfft(output), self._kernel_hat, out=spectrum)
        return np.fft.irfft(spectrum, n=self.n)


#: Median cost of one kernel application, us, measured on this project's machine (2-core AMD
#: EPYC, numpy 2.4 with OpenBLAS, interleaved, one run of ``nfdrive bench``, which prints the
#: same table for the machine it runs on): neurons -> (dense product, FFT through the gufuncs).
MEASURED_APPLY_US: dict[int, tuple[float, float]] = {
    64: (1.9, 4.5),
    90: (2.3, 4.9),
    128: (3.2, 5.4),
    180: (4.4, 6.1),
    256: (10.3, 6.4),
    360: (19.4, 7.9),
    512: (34.7, 9.0),
}

#: From this size on the FFT is applied, below it the dense product: the first size of
#: ``MEASURED_APPLY_US`` from which the FFT stays the cheaper one. A table rather than a
#: measurement at start-up, because the two differ in the last bits and a run must not depend
#: on how loaded the machine was when it started.
CIRCULANT_MIN_NEURONS = min(
    n
    for n in MEASURED_APPLY_US
    if all(fft < dense for m, (dense, fft) in MEASURED_APPLY_US.items() if m >= n)
)


def circle_interaction(n: int, params: KernelParams) -> Interaction:
    """The kernel for a uniform circle of ``n`` neurons, dense or FFT-based by size."""
    index = np.arange(n)
    # Angular distance from neuron 0, the shorter way round: periodic by construction.
    delta = 2.0 * np.pi * np.minimum(index, n - index) / n
    first_row = params.weights(delta) * (2.0 * np.pi / n)
    if n < CIRCULANT_MIN_NEURONS:
        rows = first_row[(index[None, :] - index[:, None]) % n]
        return DenseInteraction(rows)
    return CirculantInteraction(first_row)


def codebook_interaction(
    codebook: FloatArray, params: KernelParams, neuron_share: float
) -> DenseInteraction:
    """The dense kernel for any codebook of unit vectors (e.g. the neural-gas sphere).

    ``neuron_share`` is the measure of direction space one neuron stands for (``4*pi/N`` on the
    unit sphere).
    """
    return DenseInteraction(params.weights(angular_distances(codebook)) * neuron_share)
