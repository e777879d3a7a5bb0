"""A registry of named plug-ins of one kind (the adaptive laws, the allocations)."""

from __future__ import annotations

from typing import Callable, Generic, TypeVar

T = TypeVar("T")


class Registry(Generic[T]):
    """Instances of `base` under their ``name``, in the order they were registered.

    kind: what one is called in messages ("adaptive law").  flag: the command-line flag
    (and setting) that names one ("law": ``--law``)."""

    def __init__(self, base: type, kind: str, flag: str):
        self.base, self.kind, self.flag = base, kind, flag
        self._items: dict[str, T] = {}

    def add(self, item: T, replace: bool = False, check: Callable[[T], None] | None = None) -> T:
        """Add `item` under `item.name` and return it.  Refused: an instance of another type, a
        name that is not a Python identifier, a name another item holds unless `replace` (the
        same item again is allowed), and whatever `check(item)` raises, before it is added."""
        if not isinstance(item, self.base):
            raise TypeError(f"register needs an {self.base.__name__} instance, got {type(item).__name__}")
        name = item.name
        if not (isinstance(name, str) and name.isidentifier()):
            raise ValueError(f"an {self.kind} needs a name that is a Python identifier, got {name!r}")
        if name in self._items and not replace and self._items[name] != item:
            raise ValueError(f"an {self.kind} named {name!r} is registered already (pass replace=True)")
        if check is not None:
            check(item)
        self._items[name] = item
        return item

    def get(self, name: str) -> T:
        """The item `name`, or an error naming the flag and the items there are."""
        try:
            return self._items[name]
        except (KeyError, TypeError):
            raise ValueError(f"{self.flag} (--{self.flag}) must be one of {self.names()}, got {name!r}") from None

    def names(self) -> list[str]:
        return list(self._items)

    def items(self):
        return self._items.items()
