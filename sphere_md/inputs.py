"""Checks of single input values: finite numbers in a range, integers; :class:`InputError` for what fails.

The bottom of the validation layer (:mod:`sphere_md.validation` builds the model's checks on it), so that any
module may check a value without importing the model.
"""

from __future__ import annotations

import math
from numbers import Integral, Real


class InputError(ValueError):
    """Bad input: the message names the value and what would be right."""


def _number(name, value):
    if isinstance(value, bool) or not isinstance(value, Real | Integral) and not hasattr(value, "__float__"):
        raise InputError(f"{name} must be a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise InputError(f"{name} must be finite, got {x}")
    return x


def check_range(name, value, low=None, high=None, low_open=False, high_open=False):
    """``value`` as a float, checked to be finite and within the (half-)open or closed interval given."""
    x = _number(name, value)
    bad_low = low is not None and (x <= low if low_open else x < low)
    bad_high = high is not None and (x >= high if high_open else x > high)
    if bad_low or bad_high:
        left = "-inf" if low is None else f"{low:g}"
        right = "inf" if high is None else f"{high:g}"
        opening = "(" if low_open or low is None else "["
        closing = ")" if high_open or high is None else "]"
        interval = f"{opening}{left}, {right}{closing}"
        raise InputError(f"{name} must be in {interval}, got {x:g}")
    return x


def check_int(name, value, low=None, high=None):
    """``value`` as an int within [low, high]."""
    if isinstance(value, bool):
        raise InputError(f"{name} must be an integer, got {value!r}")
    try:
        as_float = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be an integer, got {value!r}") from None
    if not math.isfinite(as_float) or as_float != int(as_float):
        raise InputError(f"{name} must be an integer, got {value!r}")
    i = int(as_float)
    if (low is not None and i < low) or (high is not None and i > high):
        raise InputError(f"{name} must be an integer in [{low if low is not None else '-inf'}, "
                         f"{high if high is not None else 'inf'}], got {i}")
    return i
