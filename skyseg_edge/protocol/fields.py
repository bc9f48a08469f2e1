"""Strict coercion of message fields to their canonical Python types.

Messages are built by node code (which may hold numpy scalars) and by the decoder (which holds
whatever msgpack produced). Both go through these helpers, so a message always holds plain
`int`, `float`, `str` and `tuple` values and one set of rules decides what is valid. Wrong types
raise `TypeError`, wrong values `ValueError`; both name the field.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence

import numpy as np

#: Largest integer a field may hold: int64, so decoders in any language can read it.
MAX_INT = 2**63 - 1


def _is_bool(value: object) -> bool:
    return isinstance(value, (bool, np.bool_))


def as_int(value: object, name: str, *, minimum: int = 0, maximum: int = MAX_INT) -> int:
    """An integer in [minimum, maximum]; numpy integers are accepted, bools and floats are not."""
    if _is_bool(value):
        raise TypeError(f"{name} must be an integer, got bool")
    try:
        number = operator.index(value)
    except TypeError:
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}") from None
    if not minimum <= number <= maximum:
        raise ValueError(f"{name} must be in [{minimum}, {maximum}], got {number}")
    return number


def as_float(
    value: object,
    name: str,
    *,
    minimum: float = -math.inf,
    maximum: float = math.inf,
) -> float:
    """A finite float in [minimum, maximum]; ints and numpy numbers are accepted, bools are not."""
    if _is_bool(value) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {number}")
    if not minimum <= number <= maximum:
        raise ValueError(f"{name} must be in [{minimum}, {maximum}], got {number}")
    return number


def as_sequence(value: object, name: str, length: int) -> Sequence[object]:
    """A list, tuple or 1-D array of exactly `length` items."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        raise TypeError(f"{name} must be a sequence of {length}, got {type(value).__name__}")
    if len(value) != length:
        raise ValueError(f"{name} must have {length} items, got {len(value)}")
    return value


def as_int_tuple(value: object, name: str, length: int, *, minimum: int = 0) -> tuple[int, ...]:
    """A tuple of `length` integers, each at least `minimum`."""
    items = as_sequence(value, name, length)
    return tuple(as_int(item, f"{name}[{i}]", minimum=minimum) for i, item in enumerate(items))


def as_text(value: object, name: str, *, max_chars: int) -> str:
    """A non-empty string of at most `max_chars` characters."""
    if not isinstance(value, str):
        raise TypeError(f"{name} must be a string, got {type(value).__name__}")
    if not 0 < len(value) <= max_chars:
        raise ValueError(f"{name} must have 1 to {max_chars} characters, got {len(value)}")
    return value


def as_array(value: object, name: str, dtype: np.dtype, ndim: int) -> np.ndarray:
    """A non-empty numpy array of exactly `dtype` (byte order included) with `ndim` axes."""
    if not isinstance(value, np.ndarray):
        raise TypeError(f"{name} must be a numpy array, got {type(value).__name__}")
    if value.dtype != dtype:
        raise TypeError(f"{name} must have dtype {dtype.str}, got {value.dtype.str}")
    if value.ndim != ndim or value.size == 0:
        raise ValueError(f"{name} must be a non-empty {ndim}-D array, got shape {value.shape}")
    return value
