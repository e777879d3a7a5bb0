"""Kinds of settings read from users (flags, files, Python arguments).  A bool is not a
number here, though Python counts it as an int: ``sigma=True`` or ``--group`` read as True
is a mistake to refuse, not the value 1."""

from __future__ import annotations

import math

import numpy as np


def is_integer(value) -> bool:
    """A Python or NumPy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def in_interval(value: float, low: float, high: float, low_open: bool, high_open: bool) -> bool:
    """Whether the finite number `value` lies in the interval from `low` to `high`, each end
    excluded where `*_open` (a law's `Number`, and an export's record of one)."""
    above = value > low if low_open else value >= low
    below = value < high if high_open else value <= high
    return bool(math.isfinite(value) and above and below)


def is_real(value) -> bool:
    """A Python or NumPy integer or float, not a bool (finite or not)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
