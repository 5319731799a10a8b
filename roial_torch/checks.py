r"""The checks of numbers that every setting goes through: one rule for "an integer", one for "a number".

- An *integer* is a Python ``int`` that is not a ``bool`` (``True`` is an ``int`` to Python,
  never a trial count here); ``2.0`` is not an integer.
- A *number* is an ``int`` or a ``float`` that is not a ``bool``; a *finite* number is also
  neither ``nan`` nor ``+-inf``.

The predicates (:func:`is_integer`, :func:`is_number`) serve code that words its own message
(a study file's key, a sweep file's table); the checkers (:func:`check_integer`,
:func:`check_number`, :func:`check_numbers`) return the value and raise a :class:`SettingError`
that names the setting and what it must be. The converters (:func:`as_integer`, :func:`as_number`)
apply the same two rules to values that arrive as NumPy or torch scalars (a label read from an
array, a region's ``lambda`` as a tensor): the Python value, or ``None``.

The checkers read what numerical code hands over: a numpy scalar, a 0-d numpy array or a
0-d tensor counts as the number it holds (its ``.item()``: ``np.int64(5)`` is the integer 5,
``np.float32(0.1)`` the number 0.1, ``torch.tensor(2)`` the integer 2), and a setting that
takes several numbers (:func:`check_numbers`) takes them as a list, a tuple, a 1-d numpy
array or a 1-d tensor (one of 2 or more dimensions is refused with its shape). The checkers return
the Python value, so what a setting keeps is always a plain ``int`` or ``float``.

Every check of "an integer" or "a number" in the package goes through these functions
(``tests/test_number_checks.py`` fails on an ``isinstance(x, int)`` or ``isinstance(x, bool)``
written anywhere else).

This module has no dependency on torch.
"""

from __future__ import annotations

import math
import operator
from typing import Any

__all__ = [
    "SettingError", "as_integer", "as_number", "check_integer", "check_number", "check_numbers", "is_integer",
    "is_number",
]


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
    """``value`` as an ``int`` if it is an integer (:func:`is_integer`, or a numpy scalar, 0-d
    array or 0-d tensor holding one) of at least ``minimum``.

    Args:
        value: The value to check.
        name: The setting's name, for the message.
        minimum: The least value allowed (``None``: any integer).
        optional: Whether ``None`` is allowed (and returned).

    Raises:
        SettingError: ``"<name> must be a positive integer, got 0."`` (``minimum=1``; ``0``: a
            non-negative integer; else an integer ``>= minimum``; ``or None`` when optional).
            A numpy ``bool_``, a bool tensor and an integral float (``2.0``) are refused.
    """
    if value is None and optional:
        return None
    held = _held_number(value)
    if not is_integer(held) or (minimum is not None and held < minimum):
        raise SettingError(name, f"must be {_integer_phrase(minimum)}{' or None' if optional else ''}, got {value!r}")
    return held


def check_number(value: Any, name: str, *, positive: bool = False, optional: bool = False) -> float | None:
    """``value`` as a ``float`` if it is a finite number (:func:`is_number`), ``> 0`` if asked.

    Args:
        value: The value to check.
        name: The setting's name, for the message.
        positive: Whether the number must be ``> 0``.
        optional: Whether ``None`` is allowed (and returned).

    Raises:
        SettingError: ``"<name> must be a finite number > 0, got 0.0."`` (``"a finite number"``
            when not ``positive``; ``or None`` when optional). A numpy scalar or a 0-d array or
            tensor is checked as the number it holds.
    """
    if value is None and optional:
        return None
    value = _held_number(value)
    if not is_number(value, finite=True) or (positive and not value > 0):
        what = "a finite number" + (" > 0" if positive else "") + (" or None" if optional else "")
        raise SettingError(name, f"must be {what}, got {value!r}")
    return float(value)


def _held_number(value: Any) -> Any:
    """The Python number a numpy scalar, 0-d array or 0-d tensor holds; anything else unchanged."""
    if getattr(value, "ndim", None) == 0 and callable(getattr(value, "item", None)):
        return value.item()
    return value


def _items(value: Any) -> list[Any] | None:
    """The elements of a list, tuple, 1-d numpy array or 1-d tensor; ``None`` for anything else."""
    if isinstance(value, (list, tuple)):
        return [_held_number(v) for v in value]
    if getattr(value, "ndim", None) == 1 and callable(getattr(value, "tolist", None)):
        return list(value.tolist())  # numpy arrays and tensors: Python numbers (bools stay bools)
    return None


def _nested_shape(value: Any) -> tuple[int, ...] | None:
    """The shape of an array or tensor of 2 or more dimensions, or of a list or tuple holding a
    list, tuple, array or tensor (its length, then the first such element's shape); ``None``
    for anything else."""
    if not isinstance(value, (list, tuple)):
        ndim = getattr(value, "ndim", None)
        return tuple(int(k) for k in value.shape) if ndim is not None and ndim >= 2 else None
    inner = next((v for v in value if isinstance(v, (list, tuple)) or getattr(v, "ndim", 0) >= 1), None)
    if inner is None:
        return None
    rest = (len(inner),) if isinstance(inner, (list, tuple)) else tuple(int(k) for k in inner.shape)
    return (len(value), *rest)


def check_numbers(
    value: Any,
    name: str,
    *,
    positive: bool = False,
    increasing: bool = False,
    length: int | None = None,
    scalar: bool = False,
) -> tuple[float, ...] | float:
    """``value`` as a tuple of finite floats: a setting that takes several numbers.

    The numbers may come as a list, a tuple, a 1-d numpy array or a 1-d tensor, each element a
    number (:func:`is_number`, or a numpy scalar or 0-d tensor holding one).

    Args:
        value: The value to check.
        name: The setting's name, for the message.
        positive: Whether every number must be ``> 0``.
        increasing: Whether the numbers must be strictly increasing.
        length: How many numbers there must be (``None``: at least one).
        scalar: Whether a single number (also a 0-d array or tensor) is allowed; it is then
            returned as a ``float``, not a tuple.

    Returns:
        The numbers as a tuple of floats (a float for a single number when ``scalar``).

    Raises:
        SettingError: ``"<name> must be finite numbers > 0 (a list, tuple, array or tensor), got
            'a'."`` for what is not numbers; ``"... must be strictly increasing, got [...]"``,
            ``"... must have 3 numbers, got 2"`` for the wrong order or count.
    """
    held = _held_number(value)
    single = scalar and is_number(held)
    items = [held] if single else _items(value)
    what = "finite numbers" + (" > 0" if positive else "")
    given = "one, or a list, tuple, array or tensor" if scalar else "a list, tuple, array or tensor"
    shape = None if single else _nested_shape(value)
    if shape is not None:
        raise SettingError(name, f"must be one flat list of {what} ({given} of 1 dimension), got "
                                 f"{len(shape)} dimensions, shape {shape}: {value!r}")
    if items is None or not items or not all(is_number(v, finite=True) and (not positive or v > 0) for v in items):
        raise SettingError(name, f"must be {what} ({given}), got {value!r}")
    numbers = tuple(float(v) for v in items)
    if single:
        return numbers[0]
    if length is not None and len(numbers) != length:
        raise SettingError(name, f"must have {length} number{'s' if length != 1 else ''}, got {len(numbers)}")
    if increasing and any(numbers[j + 1] <= numbers[j] for j in range(len(numbers) - 1)):
        raise SettingError(name, f"must be strictly increasing, got {list(numbers)}")
    return numbers
