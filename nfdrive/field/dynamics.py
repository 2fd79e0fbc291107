"""Eq. 1-3: the Amari field, integrated with explicit Euler steps of ``dt / tau``.

``tau du_i/dt = -u_i - h + s_i + sum_j w_ij f(u_j)``

``f`` is the step function of eq. 2 or, as the paper's footnote 2 recommends for smoother
interaction, a sigmoid. The field holds only its activation; it knows nothing of clocks.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from nfdrive import compiled
from nfdrive.field.kernel import CirculantInteraction, Interaction, KernelParams
from nfdrive.interfaces import FloatArray, require

_FLOAT64 = np.dtype(np.float64)

#: From this size on, a field on the compiled kernels takes its sigmoid's exponentials from a
#: vectorised polynomial (``nfdrive._numba_kernels.fast_sigmoid``: within 1 ulp of the C
#: library's ``exp``, 4-5x faster) instead of the C library: there the exponentials are a third
#: of the step (``docs/performance.md``, parts 5 and 7). Below it, which holds every shipped
#: configuration (the planar fields' 360 neurons, the arm's 114) with room for twice the planar
#: resolution, every path gives the C library's bits, the same with numba as without. Above it
#: the compiled path differs from the numpy path (which keeps the C library's ``exp``) within
#: the bound that ``tests/test_planar_speed.py`` derives and checks.
FAST_EXP_MIN_NEURONS = 1024


class OutputFunction(enum.Enum):
    """The neurons' output nonlinearity ``f(u)``."""

    STEP = "step"
    SIGMOID = "sigmoid"


@dataclass(frozen=True, slots=True)
class FieldParams:
    """Parameters of eq. 3 and of the kernel (eq. 5). See ``DEFAULT_FIELD`` for the reasons."""

    #: tau: time scale of the dynamics, seconds.
    tau_s: float
    #: h: resting level; without stimulus a neuron settles at ``-h``.
    resting_level: float
    kernel: KernelParams
    output: OutputFunction = OutputFunction.SIGMOID
    #: Slope of the sigmoid output (ignored for the step function).
    output_beta: float = 4.0

    def __post_init__(self) -> None:
        require(self.tau_s > 0.0, "tau_s", "a positive time in seconds", self.tau_s)
        require(self.output_beta > 0.0, "output_beta", "a positive slope", self.output_beta)


#: Defaults for a planar field with a target stimulus in [0, 2] (``C' = 2``) and obstacles at
#: ``s'' = -4``, found by a parameter scan against the behaviours the
#: paper relies on. They give exactly one stable, self-stabilising (a2-type) peak:
#:
#: * ``h = 0.5``: a neuron up to 120 degrees off the target direction (``s' > h``) can start a
#:   peak by itself, so after a collapse the field re-forms a peak in any free direction that
#:   is not pointing away from the target;
#: * ``gamma = 0.4 rad`` (23 degrees): the peak is about 60 degrees wide, narrow enough to pick
#:   one side of an obstacle, wide enough to be resolved by 90 neurons;
#: * ``k = 8``: the local excitation (``k*gamma*sqrt(pi) ~ 5.7`` over a full peak) outweighs
#:   ``h`` plus the inhibition, so an established peak holds on a stimulus of 0.3 C' while a
#:   stimulus of C' lies opposite (hysteresis, the paper's fig. 3), and sustains itself briefly
#:   without any stimulus;
#: * ``H0 = 4``: a peak of ~1 rad inhibits every other neuron by more than ``C' - h = 1.5``, so
#:   a bimodal stimulus still gives one peak; a stimulus of ``s''`` everywhere collapses it;
#: * ``tau = 0.05 s``: the peak follows a target direction turning at 10 degrees/s within about
#:   10 degrees; the controller sub-steps so that ``dt/tau <= 0.5`` at any loop rate;
#: * sigmoid output with slope 4: the smooth version of eq. 2 that footnote 2 recommends.
DEFAULT_FIELD = FieldParams(
    tau_s=0.05,
    resting_level=0.5,
    kernel=KernelParams(excitation=8.0, width_rad=0.4, global_inhibition=4.0),
    output=OutputFunction.SIGMOID,
    output_beta=4.0,
)


class NeuralField:
    """The activation ``u`` of a field of neurons and its Euler step.

    The hot path allocates nothing: the output, the rate and the kernel's transforms live in
    buffers made once, and the output function is chosen once, not per step.
    """

    def __init__(
        self,
        params: FieldParams,
        interaction: Interaction,
        n: int,
        *,
        fast_exp_min_neurons: int = FAST_EXP_MIN_NEURONS,
    ) -> None:
        self.params = params
        self.interaction = interaction
        self.n = n
        self.activation = np.full(n, -params.resting_level, dtype=np.float64)
        self._output = np.empty(n)
        self._rate = np.empty(n)
        self._tau_s = params.tau_s
        self._resting_level = params.resting_level
        self._minus_beta = -params.output_beta
        #: ``FAST_EXP_MIN_NEURONS`` unless told otherwise (the benchmark's baseline with the C
        #: library's exponentials at every size).
        self._fast_exp_min_neurons = fast_exp_min_neurons
        self._output_function: Callable[[], FloatArray] = (
            self._step_output if params.output is OutputFunction.STEP else self._sigmoid
        )
        #: What ``field_step`` takes besides the activation, the stimulus and the ratio (in
        #: its order, the ratio's place marked by None), or None: no fused step.
        self._fused: tuple[Any, ...] | None = None
        self._kernels: compiled.Kernels | None = None
        #: The compiled sigmoid (the C library's ``exp``, or the fast one from
        #: ``FAST_EXP_MIN_NEURONS``), or None: numpy's passes.
        self._sigmoid_kernel: Callable[[FloatArray, float, FloatArray], None] | None = None
        self.kernels = compiled.kernels()

    @property
    def kernels(self) -> compiled.Kernels | None:
        """The compiled loops (``nfdrive.compiled``), or None: the numpy passes."""
        return self._kernels

    @kernels.setter
    def kernels(self, kernels: compiled.Kernels | None) -> None:
        self._kernels = kernels
        self._sigmoid_kernel = None
        if kernels is not None:
            self._sigmoid_kernel = kernels.fast_sigmoid if self.fast_exp else kernels.sigmoid
        self._fused = None
        fused = self._compiled_step_arguments(kernels)
        if fused is not None and self._same_as_numpy(fused):
            self._fused = fused

    @property
    def fast_exp(self) -> bool:
        """True when the sigmoid's exponentials are the compiled polynomial's, not the C
        library's (compiled kernels and at least ``FAST_EXP_MIN_NEURONS`` neurons)."""
        return self._kernels is not None and self.n >= self._fast_exp_min_neurons

    @property
    def compiled_step(self) -> bool:
        """True when a step is one compiled call (``field_step``), checked to give the numpy
        passes' results bit for bit when the kernels were set."""
        return self._fused is not None

    def _compiled_step_arguments(self, kernels: compiled.Kernels | None) -> tuple[Any, ...] | None:
        """The arguments of the whole step in one compiled call (``field_step``: the sigmoid,
        the kernel's transforms through numpy's own loops, the Euler update), where it
        applies. Held as arguments, not in a closure, so that a copy of the field would step
        its own arrays."""
        if kernels is None or self.params.output is not OutputFunction.SIGMOID:
            return None
        if not isinstance(self.interaction, CirculantInteraction):
            return None
        arguments = self.interaction.compiled_step_arguments()
        if arguments is None:
            return None
        return (
            self._output,
            arguments.spectrum,
            arguments.kernel_hat,
            arguments.lateral,
            self._resting_level,
            self._minus_beta,
            arguments.inverse_scale,
            arguments.forward_loop,
            arguments.inverse_loop,
            self.fast_exp,
        )

    def _fused_step(self, fused: tuple[Any, ...], stimulus: FloatArray, ratio: float) -> None:
        """One step by ``field_step`` with the arguments ``fused``."""
        assert self._kernels is not None
        (
            output,
            spectrum,
            kernel_hat,
            lateral,
            level,
            minus_beta,
            scale,
            forward,
            inverse,
            fast,
        ) = fused
        self._kernels.field_step(
            self.activation,
            stimulus,
            output,
            spectrum,
            kernel_hat,
            lateral,
            level,
            ratio,
            minus_beta,
            scale,
            forward,
            inverse,
            fast,
        )

    def _same_as_numpy(self, fused: tuple[Any, ...]) -> bool:
        """Whether the fused step gives exactly what the numpy passes do on this machine (its
        complex product follows numpy's, which uses fused multiply-adds where the CPU has
        them), on random activations and stimuli; the activation is left as it was. With the
        fast exponentials the numpy passes take their sigmoid from the same compiled loop:
        what is checked is the rest of the step (``tests/test_field.py`` checks the sigmoid)."""
        kept = self.activation.copy()
        sigmoid_kernel = self._sigmoid_kernel
        if not self.fast_exp:
            self._sigmoid_kernel = None
        kernels, self._kernels = self._kernels, None
        rng = np.random.default_rng(self.n)
        same = True
        try:
            for _ in range(3):
                start = rng.uniform(-6.0, 6.0, self.n)
                stimulus = rng.uniform(-4.0, 2.0, self.n)
                self.activation[:] = start
                expected = self.step(stimulus, 0.5 * self._tau_s).copy()
                self.activation[:] = start
                self._kernels = kernels
                self._fused_step(fused, stimulus, 0.5)
                self._kernels = None
                same = same and bool(np.array_equal(self.activation, expected))
        finally:
            self._kernels = kernels
            self._sigmoid_kernel = sigmoid_kernel
            self.activation[:] = kept
        return same

    def reset(self) -> None:
        """Return every neuron to the resting level (no peak)."""
        self.activation.fill(-self.params.resting_level)

    def output(self) -> FloatArray:
        """``f(u)``: eq. 2 step function or its sigmoid replacement, into a reused buffer."""
        return self._output_function()

    def _step_output(self) -> FloatArray:
        return np.greater_equal(self.activation, 0.0, out=self._output)

    def _sigmoid(self) -> FloatArray:
        # 1 / (1 + exp(-beta u)) in place, no temporaries. Only the upper clip of exp's argument
        # (at 60) matters: below -60, 1 + exp(x) is 1.0 exactly with or without it.
        out = self._output
        if self._sigmoid_kernel is not None:  # in one pass (see FAST_EXP_MIN_NEURONS)
            self._sigmoid_kernel(self.activation, self._minus_beta, out)
            return out
        np.multiply(self.activation, self._minus_beta, out=out)
        np.minimum(out, 60.0, out=out)
        np.exp(out, out=out)
        out += 1.0
        return np.reciprocal(out, out=out)

    def step(self, stimulus: FloatArray, dt_s: float) -> FloatArray:
        """Advance the field by ``dt_s`` under ``stimulus`` (eq. 3); returns the activation."""
        ratio = dt_s / self._tau_s
        if not 0.0 < ratio <= 1.0 or not math.isfinite(ratio):
            raise ValueError(f"Euler step dt/tau must be in (0, 1], got {ratio}")
        activation = self.activation
        fused = self._fused
        if fused is not None and stimulus.dtype is _FLOAT64 and stimulus.shape == activation.shape:
            self._fused_step(fused, stimulus, ratio)  # the whole step in one compiled call
            return activation
        lateral = self.interaction.apply(self._output_function())
        if (
            self._kernels is not None
            and stimulus.dtype == np.float64
            and stimulus.shape == activation.shape
        ):  # the same operations in one pass
            self._kernels.euler(activation, stimulus, self._resting_level, lateral, ratio)
            return activation
        rate = self._rate
        np.subtract(stimulus, self.activation, out=rate)
        rate -= self._resting_level
        rate += lateral
        rate *= ratio
        self.activation += rate
        return self.activation
