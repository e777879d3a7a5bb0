"""Kinds of settings read from users (flags, files, Python arguments).  A bool is not a
number here, though Python counts it as an int: ``sigma=True`` or ``--group`` read as True
is a mistake to refuse, not the value 1."""

from __future__ import annotations

import numpy as np


def is_integer(value) -> bool:
    """A Python or NumPy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def is_real(value) -> bool:
    """A Python or NumPy integer or float, not a bool (finite or not)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
