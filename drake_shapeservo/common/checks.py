"""Argument checks shared by the systems (one place for the wording)."""

import math


def CheckPositiveFinite(
    name: str, value, error: type[Exception] = ValueError
) -> float:
    """Returns ``float(value)`` if it is a finite number > 0.

    Raises:
      error: naming the argument and the value it got.
    """
    try:
        number = float(value)
    except (TypeError, ValueError) as e:
        raise error(f"{name} must be a number, got {value!r}.") from e
    if not (math.isfinite(number) and number > 0.0):
        raise error(f"{name} must be positive and finite, got {value!r}.")
    return number
