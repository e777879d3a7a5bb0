"""A registry of named plug-ins of one kind (the adaptive laws, the allocations)."""

from __future__ import annotations

import importlib
from typing import Callable, Generic, TypeVar

T = TypeVar("T")


class Registry(Generic[T]):
    """Instances of `base` under their ``name``, in the order they were registered.

    kind: what one is called in messages ("adaptive law").  flag: the command-line flag
    (and setting) that names one ("law": ``--law``).  builtins: the module that registers the
    built-in items, imported at the first look-up (so the registry is full whoever looks
    first: a `ControllerConfig`, a gains file); base: the items' class, set by that module
    (`bind`) since it is defined above this one."""

    def __init__(self, kind: str, flag: str, builtins: str, base: type | None = None):
        self.base, self.kind, self.flag, self.builtins = base, kind, flag, builtins
        self._items: dict[str, T] = {}
        self._loaded = False

    def bind(self, base: type) -> None:
        """The class every item must be an instance of."""
        self.base = base

    def _load(self) -> None:
        if not self._loaded:
            self._loaded = True  # before the import: its registrations come back through `add`
            importlib.import_module(self.builtins)

    def add(self, item: T, replace: bool = False, check: Callable[[T], None] | None = None) -> T:
        """Add `item` under `item.name` and return it.  Refused: an instance of another type, a
        name that is not a Python identifier, a name another item holds unless `replace` (the
        same item again is allowed), and whatever `check(item)` raises, before it is added."""
        if self.base is not None and not isinstance(item, self.base):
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
        self._load()
        try:
            return self._items[name]
        except (KeyError, TypeError):
            raise ValueError(f"{self.flag} (--{self.flag}) must be one of {self.names()}, got {name!r}") from None

    def names(self) -> list[str]:
        self._load()
        return list(self._items)

    def items(self):
        self._load()
        return self._items.items()


#: The control allocations (12) of the tick (`coopjax.allocations`).
ALLOCATIONS: Registry = Registry("allocation", "allocation", "coopjax.allocations")
#: The adaptive laws (10) of the tick (`coopjax.laws`).
LAWS: Registry = Registry("adaptive law", "law", "coopjax.laws")


def declared_numbers() -> dict:
    """{number: (the law that declared it first, its declaration)} over the registered laws
    (each law's ``numbers``: `coopjax.laws.Number`)."""
    declared: dict = {}
    for name, law in LAWS.items():
        for n in law.numbers:
            declared.setdefault(n.name, (name, n))
    return declared


def law_number(name: str):
    """The declaration (`coopjax.laws.Number`) of a law's number by its name, or an error
    listing the numbers there are."""
    declared = declared_numbers()
    try:
        return declared[name][1]
    except KeyError:
        raise ValueError(f"{name!r} is no number of any adaptive law; the laws' numbers are "
                         f"{sorted(declared)}") from None


def law_numbers() -> dict:
    """{name: Number} of every registered law's numbers."""
    return {k: n for k, (_, n) in declared_numbers().items()}
