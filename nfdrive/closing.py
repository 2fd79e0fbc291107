"""The context-manager protocol of everything that owns a resource and has an idempotent
``close()`` (STYLE.md, habit 4), written once: ``with Thing(...) as thing:`` closes it on the
way out, whatever ends the block."""

from __future__ import annotations

from abc import ABC, abstractmethod
from types import TracebackType
from typing import Self

__all__ = ["Closing"]


class Closing(ABC):
    """Base of a class whose ``close()`` releases what it holds; ``__enter__`` returns the
    object (override it to start something first), ``__exit__`` closes it and lets any
    exception through."""

    __slots__ = ()

    @abstractmethod
    def close(self) -> None:
        """Release what the object holds; idempotent."""

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
