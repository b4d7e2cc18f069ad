"""The one way core reports trouble: exceptions whose message tells the user what to change."""

import math


class WeatheringError(ValueError):
    """Bad input. The message names the offending value and what would be accepted."""


class Cancelled(Exception):
    """Raised through a progress callback when the user asked to stop; nothing was written."""


def finite_number(name: str, value, *, minimum=None) -> float:
    """`value` as a float, or a WeatheringError naming `name` when it is not a finite number ≥ minimum."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise WeatheringError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise WeatheringError(f"{name} must be a finite number, got {value!r}")
    if minimum is not None and v < minimum:
        raise WeatheringError(f"{name} must be ≥ {minimum:g}, got {value!r}")
    return v


def whole_number(name: str, value, *, minimum: int = 0) -> int:
    """`value` as an int, or a WeatheringError naming `name` when it is not a whole number ≥ minimum."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(value, "__index__"):
        raise WeatheringError(f"{name} must be a whole number ≥ {minimum}, got {value!r}")
    try:
        whole = int(value)
    except (TypeError, ValueError, OverflowError):
        raise WeatheringError(f"{name} must be a whole number ≥ {minimum}, got {value!r}") from None
    if whole != value or whole < minimum:
        raise WeatheringError(f"{name} must be a whole number ≥ {minimum}, got {value!r}")
    return whole


def positive_number(name: str, value) -> float:
    """`value` as a float, or a WeatheringError naming `name` when it is not a finite number > 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise WeatheringError(f"{name} must be a positive number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise WeatheringError(f"{name} must be a positive number, got {value!r}")
    return v


def distinct(a, b) -> tuple[str, str]:
    """a and b as text with as few significant digits as tell them apart, for messages about two numbers
    that differ (a gap of 1e-7 must not read "from 0.5 to 0.5")."""
    for digits in range(6, 18):
        shown = f"{a:.{digits}g}", f"{b:.{digits}g}"
        if shown[0] != shown[1]:
            return shown
    return repr(float(a)), repr(float(b))
