r"""The checks of numbers that every setting goes through: one rule for "an integer", one for "a number".

- An *integer* is a Python ``int`` that is not a ``bool`` (``True`` is an ``int`` to Python,
  never a trial count here); ``2.0`` is not an integer.
- A *number* is an ``int`` or a ``float`` that is not a ``bool``; a *finite* number is also
  neither ``nan`` nor ``+-inf``.

The predicates (:func:`is_integer`, :func:`is_number`) serve code that words its own message
(a study file's key, a sweep file's table); the checkers (:func:`check_integer`,
:func:`check_number`) return the value and raise a :class:`SettingError` that names the setting
and what it must be. The converters (:func:`as_integer`, :func:`as_number`) apply the same two
rules to values that arrive as NumPy or torch scalars (a label read from an array, a region's
``lambda`` as a tensor): the Python value, or ``None``.

Every check of "an integer" or "a number" in the package goes through these functions
(``tests/test_structure.py`` fails on an ``isinstance(x, int)`` or ``isinstance(x, bool)``
written anywhere else).

This module has no dependency on torch.
"""

from __future__ import annotations

import math
import operator
from typing import Any

__all__ = ["SettingError", "as_integer", "as_number", "check_integer", "check_number", "is_integer", "is_number"]


class SettingError(ValueError):
    """A setting with a value it cannot take.

    Attributes:
        setting: The setting's name (e.g. ``"ordinal_noise"``, ``"refit.every"``).
        problem: What is wrong, without the name (``"must be a positive integer, got 0"``).
    """

    def __init__(self, setting: str, problem: str) -> None:
        self.setting = setting
        self.problem = problem
        super().__init__(f"{setting} {problem}.")


def is_integer(value: Any) -> bool:
    """Whether ``value`` is an ``int`` and not a ``bool``."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_number(value: Any, *, finite: bool = False) -> bool:
    """Whether ``value`` is an ``int`` or ``float`` and not a ``bool`` (and finite, if asked)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    return not finite or math.isfinite(value)


def _scalar(value: Any) -> Any:
    """The Python value of a NumPy or torch scalar (or one-element array), else ``value``;
    ``None`` for an array of several elements."""
    if hasattr(value, "dtype") and callable(getattr(value, "item", None)):
        try:
            return value.item()
        except (ValueError, RuntimeError):  # NumPy, torch: more than one element
            return None
    return value


def as_integer(value: Any) -> int | None:
    """The ``int`` that ``value`` denotes if it is an integer: a Python ``int``, a NumPy integer,
    a one-element integer array or tensor, or anything else with ``__index__``; ``None`` for a
    ``bool`` (Python's, NumPy's or torch's), a floating-point number or anything else."""
    value = _scalar(value)
    if isinstance(value, bool):
        return None
    try:
        return operator.index(value)
    except TypeError:
        return None


def as_number(value: Any) -> float | None:
    """The ``float`` that ``value`` denotes if it is a number (:func:`is_number`), given as a
    Python value, a NumPy scalar or a one-element array or tensor; ``None`` for a ``bool``, a
    string or anything else."""
    value = _scalar(value)
    return float(value) if is_number(value) else None


def _integer_phrase(minimum: int | None) -> str:
    if minimum == 1:
        return "a positive integer"
    if minimum == 0:
        return "a non-negative integer"
    return "an integer" if minimum is None else f"an integer >= {minimum}"


def check_integer(value: Any, name: str, *, minimum: int | None = None, optional: bool = False) -> int | None:
    """``value`` if it is an integer (:func:`is_integer`) of at least ``minimum``.

    Args:
        value: The value to check.
        name: The setting's name, for the message.
        minimum: The least value allowed (``None``: any integer).
        optional: Whether ``None`` is allowed (and returned).

    Raises:
        SettingError: ``"<name> must be a positive integer, got 0."`` (``minimum=1``; ``0``: a
            non-negative integer; else an integer ``>= minimum``; ``or None`` when optional).
    """
    if value is None and optional:
        return None
    if not is_integer(value) or (minimum is not None and value < minimum):
        raise SettingError(name, f"must be {_integer_phrase(minimum)}{' or None' if optional else ''}, got {value!r}")
    return value


def check_number(value: Any, name: str, *, positive: bool = False, optional: bool = False) -> float | None:
    """``value`` as a ``float`` if it is a finite number (:func:`is_number`), ``> 0`` if asked.

    Args:
        value: The value to check.
        name: The setting's name, for the message.
        positive: Whether the number must be ``> 0``.
        optional: Whether ``None`` is allowed (and returned).

    Raises:
        SettingError: ``"<name> must be a finite number > 0, got 0.0."`` (``"a finite number"``
            when not ``positive``; ``or None`` when optional).
    """
    if value is None and optional:
        return None
    if not is_number(value, finite=True) or (positive and not value > 0):
        what = "a finite number" + (" > 0" if positive else "") + (" or None" if optional else "")
        raise SettingError(name, f"must be {what}, got {value!r}")
    return float(value)
