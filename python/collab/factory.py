"""Name -> factory tables (`Factories`), used for policies (`collab.policies.POLICIES`) and
experts (`collab.experts.EXPERTS`), and later for anything else chosen by name on a command
line. (The model registry is `collab.registry`.)

A factory is a callable (a class, a function) or a ``"module:attr"`` string, imported when
first used: a policy that needs torch can be registered without importing torch.

>>> POLICIES = Factories("policy")
>>> POLICIES.register("random", RandomPolicy)               # doctest: +SKIP
>>> @POLICIES.register("mine")                              # doctest: +SKIP
... class MyPolicy(Policy): ...
>>> POLICIES.make("random", seed=0)                         # doctest: +SKIP
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator
from typing import Any, TypeVar, overload

T = TypeVar("T")
Factory = Callable[..., Any]


class Factories[T]:
    """Names -> factories of ``T``. ``kind`` names what it holds in error messages."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._factories: dict[str, Factory | str] = {}

    @overload
    def register(self, name: str) -> Callable[[Factory], Factory]: ...
    @overload
    def register(self, name: str, factory: Factory | str) -> Factory | str: ...

    def register(self, name: str, factory: Factory | str | None = None):
        """Registers ``factory`` under ``name`` (a second registration of a name is an
        error); without ``factory``, returns a decorator."""
        if factory is None:
            return lambda f: self.register(name, f)
        if not name or not isinstance(name, str):
            raise ValueError(f"{self.kind} name must be a non-empty string, got {name!r}")
        if name in self._factories:
            raise ValueError(f"{self.kind} {name!r} is already registered")
        if isinstance(factory, str):
            if factory.count(":") != 1:
                raise ValueError(f"{self.kind} {name!r}: a lazy factory is 'module:attr', got {factory!r}")
        elif not callable(factory):
            raise TypeError(f"{self.kind} {name!r}: factory must be callable or 'module:attr', got {factory!r}")
        self._factories[name] = factory
        return factory

    def factory(self, name: str) -> Factory:
        """The factory registered as ``name`` (a lazy one is imported now)."""
        try:
            f = self._factories[name]
        except KeyError:
            raise KeyError(f"unknown {self.kind} {name!r} (known: {self.names()})") from None
        if isinstance(f, str):
            module, attr = f.split(":")
            f = self._factories[name] = getattr(importlib.import_module(module), attr)
        return f

    def make(self, name: str, /, **kwargs: Any) -> T:
        """Builds the ``name`` registered ``T`` with ``kwargs``."""
        return self.factory(name)(**kwargs)

    def names(self) -> list[str]:
        return sorted(self._factories)

    def __contains__(self, name: object) -> bool:
        return name in self._factories

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self._factories)

    def __getitem__(self, name: str) -> Factory:
        return self.factory(name)

    def __repr__(self) -> str:
        return f"Factories({self.kind!r}, {self.names()})"


__all__ = ["Factories"]
