"""What every controller wrapper shares (the scan filter in front of a controller, recovery
around it): the inner controller's parameters and directions are the wrapper's."""

from __future__ import annotations

from typing import Any, TypeVar

T = TypeVar("T")


class WrappedController:
    """A controller around ``inner``: its ``params`` and ``directions_rad`` are the inner
    controller's, and ``reset`` resets it (a subclass resets its own state too)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner

    @property
    def params(self) -> Any:
        """The inner controller's parameters (set through the wrapper too: ``cmd/params``)."""
        return self.inner.params

    @params.setter
    def params(self, params: Any) -> None:
        self.inner.params = params

    @property
    def directions_rad(self) -> Any:
        """The inner controller's neuron directions."""
        return self.inner.directions_rad

    def reset(self) -> None:
        """Reset the inner controller."""
        self.inner.reset()


def find_wrapped(controller: Any, kind: type[T]) -> T | None:
    """The controller of type ``kind`` in a chain of wrappers (``.inner``), if any."""
    while controller is not None:
        if isinstance(controller, kind):
            return controller
        controller = getattr(controller, "inner", None)
    return None
