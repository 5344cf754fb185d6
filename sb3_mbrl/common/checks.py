"""Checks of user settings that fail early with a ValueError naming the parameter and what is allowed."""

import math
from numbers import Integral, Real
from typing import Any


def check_int(name: str, value: Any, minimum: int = 1, maximum: int | None = None, maximum_name: str = "") -> int:
    """``value`` as an int in ``[minimum, maximum]``; floats (``2.5``, even ``2.0``) and bools are refused."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ValueError(f"{name} must be an int, got {value!r} ({type(value).__name__})")
    upper = "" if maximum is None else f" and <= {maximum_name}={maximum}" if maximum_name else f" and <= {maximum}"
    if value < minimum or (maximum is not None and value > maximum):
        raise ValueError(f"{name} must be an int >= {minimum}{upper}, got {value}")
    return int(value)


def check_float(name: str, value: Any, minimum: float = 0.0, below: float | None = None) -> float:
    """``value`` as a finite float ``>= minimum`` (and ``< below``); NaN, inf and non-numbers are refused."""
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if value < minimum or (below is not None and value >= below):
        allowed = f"in [{minimum}, {below})" if below is not None else f">= {minimum}"
        raise ValueError(f"{name} must be {allowed}, got {value}")
    return float(value)


def check_bool(name: str, value: Any) -> bool:
    """``value`` as a bool; 0, 1, "yes" and other truthy stand-ins are refused."""
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return value


def lookup_class(parameter: str, name: Any, registry: dict[str, type], base: type) -> type:
    """The class a setting names: a key of ``registry``, or a subclass of ``base`` given directly."""
    if isinstance(name, type) and issubclass(name, base):
        return name
    if not isinstance(name, str) or name not in registry:
        raise ValueError(f"{parameter} must be one of {sorted(registry)} or a {base.__name__} subclass, got {name!r}")
    return registry[name]
