"""Checks of the values users pass in: real numbers, integers, positive quantities and seeds,
each refusing bools, strings and NaN with an error that names the argument and what it got."""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np
import torch


def real(value: Any, name: str, low: float = -math.inf, high: float = math.inf, *, open_low: bool = False,
         open_high: bool = False) -> float:
    """``value`` as a finite float in ``[low, high]`` (a bound open where asked): a real number or a
    one-element tensor or array. ``TypeError`` for a non-number (bools included), ``ValueError``
    for NaN, infinity or a value outside the interval."""
    if isinstance(value, (torch.Tensor, np.ndarray)) and np.prod(value.shape, dtype=int) == 1:
        value = value.item()
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}: {value!r}")
    value = float(value)
    inside = (value > low if open_low else value >= low) and (value < high if open_high else value <= high)
    if not math.isfinite(value) or not inside:
        if math.isinf(low) and math.isinf(high):
            raise ValueError(f"{name} must be finite, got {value!r}")
        interval = f"{'(' if open_low else '['}{low:g}, {high:g}{')' if open_high else ']'}"
        raise ValueError(f"{name} must be finite and in {interval}, got {value!r}")
    return value


def positive(value: Any, name: str, allow_zero: bool = False) -> float:
    """``value`` as a finite float above 0 (at least 0 with ``allow_zero``): a real number or a
    one-element tensor or array, as ``real``. ``TypeError`` for a non-number, ``ValueError`` for
    NaN, infinity or a value out of range."""
    value = real(value, name)
    if value < 0 or (value == 0 and not allow_zero):
        raise ValueError(f"{name} must be a {'non-negative' if allow_zero else 'positive'} finite number, got {value!r}")
    return value


def integer(value: Any, name: str, low: int = 0, hint: str = "") -> int:
    """``value`` as an int of at least ``low`` (bools refused); ``ValueError`` otherwise, with ``hint``
    appended to the message."""
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{name} must be an int >= {low}{hint}, got {value!r}")
    return value


# Seeds: numpy's legacy generator (``np.random.seed``, which Pyro's ``set_rng_seed`` calls) takes
# 32-bit seeds only; torch's and numpy's newer generators take more, so 32 bits bound every seed
# (the derived ones, seed + small offsets, stay within torch's 64 bits).
MAX_SEED = 2**32 - 1


def seed(value: Any, name: str = "seed") -> int:
    """``value`` as a seed: an int in ``[0, MAX_SEED]`` (numpy integers too, bools refused).
    ``TypeError`` for a non-int, ``ValueError`` outside the range."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an int in [0, 2**32 - 1], got {type(value).__name__}: {value!r}")
    if not 0 <= value <= MAX_SEED:
        raise ValueError(f"{name} must be an int in [0, 2**32 - 1], got {value!r}")
    return int(value)
