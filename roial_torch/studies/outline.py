r"""What reading a study needs of its configuration, without torch: :class:`StudyOutline`.

``roial status`` and ``roial export`` read a study through its stored configuration (the
layout of :meth:`StudyConfig.to_dict <roial_torch.studies.StudyConfig.to_dict>`); building the
:class:`~roial_torch.studies.StudyConfig`, whose action space is made of tensors, would import
torch. This module also holds what every layer of the study file shares: the error
(:class:`StudyConfigError`, naming the file and the key) and the size limit of a finite space
(:data:`MAX_ACTIONS`), checked here before a space is built.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from roial_torch.checks import is_integer, is_number
from roial_torch.presets import PAPER_EXOSKELETON as _EXO

__all__ = ["MAX_ACTIONS", "StudyConfigError", "StudyOutline", "TrialSchedule", "space_outline", "too_many_actions"]

#: The most actions a finite space (a grid or a list of points) may have. Every action is held
#: in memory and scored for the model summary of ``roial status``; a larger space belongs in a
#: ``box`` (continuous) space, whose candidates are drawn at random.
MAX_ACTIONS = 1_000_000

class StudyConfigError(ValueError):
    """An invalid study configuration.

    Attributes:
        key: Dotted key at fault (e.g. ``"model.thresholds"``), or ``None``.
        problem: What is wrong.
        path: File the configuration came from, or ``None``.
    """

    def __init__(self, problem: str, *, key: str | None = None, path: str | os.PathLike | None = None) -> None:
        self.problem = problem
        self.key = key
        self.path = None if path is None else os.fspath(path)
        where = []
        if self.path is not None:
            where.append(self.path)
        if key is not None:
            where.append(f"key '{key}'")
        super().__init__(f"{': '.join(where)}: {problem}" if where else problem)

def too_many_actions(count: int) -> str:
    """The problem of a finite space of ``count`` actions, more than :data:`MAX_ACTIONS`."""
    return (
        f"has {count:,} actions, more than the limit of {MAX_ACTIONS:,} (roial_torch.studies.MAX_ACTIONS): "
        "use fewer values per parameter, or a \"box\" (continuous) space"
    )

def space_outline(d: Any) -> tuple[str, tuple[str, ...], tuple[str, ...], int | None]:
    """``(type, names, units, number of actions)`` of a space description, checked without torch.

    Catches what building the space would choke on before it is built: a string where a list
    is required (``names = "ab"`` is not ``["a", "b"]``), a range too wide to subtract, and
    more than :data:`MAX_ACTIONS` actions (a grid of ``10**12`` values must never be
    allocated). The rest is checked by :func:`~roial_torch.spaces.space_from_dict`.
    """

    def fail(key: str, problem: str) -> None:
        raise StudyConfigError(problem, key=key)

    if not isinstance(d, Mapping):
        fail("space", f"must be a table, got {d!r}")
    kind = d.get("type")
    if kind in ("grid", "box"):
        params = d.get("parameters")
        if not isinstance(params, list) or not params:
            fail("space.parameters", f"must be a non-empty list of [[space.parameters]] tables, got {params!r}")
        names, units, count = [], [], 1
        for i, p in enumerate(params):
            key = f"space.parameters[{i}]"
            if not isinstance(p, Mapping):
                fail(key, f"must be a table, got {p!r}")
            name, unit = p.get("name"), p.get("units", "")
            if not isinstance(name, str) or not isinstance(unit, str):
                fail(key, f"name and units must be strings, got {name!r} and {unit!r}")
            lower, upper = p.get("lower"), p.get("upper")
            if is_number(lower, finite=True) and is_number(upper, finite=True) and lower < upper:
                width = upper - lower
                if not math.isfinite(width):
                    fail(key, f"the range {lower!r}..{upper!r} is too wide: upper - lower overflows")
                n, step = p.get("num_values"), p.get("step")
                if kind == "grid" and is_number(step, finite=True) and step > 0:
                    ratio = width / step
                    if not ratio < MAX_ACTIONS:
                        fail(f"{key}.step", f"gives {ratio:.3g} values, more than the limit of {MAX_ACTIONS:,}")
                    n = round(ratio) + 1
                if kind == "grid" and is_integer(n):
                    if n > MAX_ACTIONS:
                        fail(f"{key}.num_values", f"is {n:,}, more than the limit of {MAX_ACTIONS:,} actions")
                    count *= max(n, 1)
            names.append(name)
            units.append(unit)
        if kind == "grid" and count > MAX_ACTIONS:
            fail("space", too_many_actions(count))
        return kind, tuple(names), tuple(units), count if kind == "grid" else None
    if kind == "finite":
        for key in ("names", "units", "points"):
            v = d.get(key, [])
            if not isinstance(v, list):
                fail(f"space.{key}", f"must be a list, got {v!r}")
        names, points = d.get("names", []), d["points"] if "points" in d else []
        units = d.get("units") or [""] * len(names)
        if not all(isinstance(v, str) for v in (*names, *units)):
            fail("space", f"names and units must be lists of strings, got {names!r} and {units!r}")
        if len(points) > MAX_ACTIONS:
            fail("space.points", too_many_actions(len(points)))
        return kind, tuple(names), tuple(units), len(points)
    fail("space.type", f'must be "grid", "box" or "finite", got {kind!r}')
    raise AssertionError  # unreachable: fail raises


class TrialSchedule:
    """The trial schedule shared by :class:`~roial_torch.studies.StudyConfig` and :class:`StudyOutline`."""

    training_trials: int
    validation_trials: int

    @property
    def total_trials(self) -> int:
        """``training_trials + validation_trials``."""
        return self.training_trials + self.validation_trials

    def phase_of(self, trial_index: int) -> str:
        """``"training"`` for the first ``training_trials`` trials, then ``"validation"``."""
        return "training" if trial_index < self.training_trials else "validation"


@dataclass(frozen=True)
class StudyOutline(TrialSchedule):
    """What reading a study needs of its configuration, taken from the stored dict without torch.

    ``roial status`` and ``roial export`` read a study through this (building the
    :class:`StudyConfig`, whose action space is made of tensors, would import torch).

    Attributes:
        name: Study name.
        space_type: ``"grid"``, ``"box"`` or ``"finite"``.
        parameter_names: The ``d`` parameter names.
        units: Their units (``""`` for none).
        num_actions: Number of actions of a finite space, ``None`` for a box.
        category_names: The ``r`` category names, label 0 first.
        training_trials: Number of training trials.
        validation_trials: Number of validation trials.
    """

    name: str
    space_type: str
    parameter_names: tuple[str, ...]
    units: tuple[str, ...]
    num_actions: int | None
    category_names: tuple[str, ...]
    training_trials: int
    validation_trials: int

    @property
    def dim(self) -> int:
        """Number of parameters ``d``."""
        return len(self.parameter_names)

    @property
    def num_categories(self) -> int:
        """Number of ordinal categories ``r``."""
        return len(self.category_names)

    @classmethod
    def from_dict(cls, data: Any) -> StudyOutline:
        """The outline of :meth:`StudyConfig.to_dict` output (a stored configuration).

        Raises:
            StudyConfigError: naming the key that is missing or of the wrong type.
        """
        if not isinstance(data, Mapping):
            raise StudyConfigError(f"the configuration must be a table/dict, got {type(data).__name__}")
        study = data.get("study")
        if not isinstance(study, Mapping):
            raise StudyConfigError(f"must be a table, got {study!r}", key="study")
        name = study.get("name")
        if not isinstance(name, str) or not name.strip():
            raise StudyConfigError(f"must be a non-empty string, got {name!r}", key="study.name")
        counts = []
        for key, default, least in (("training_trials", _EXO.training_trials, 1),
                                    ("validation_trials", _EXO.validation_trials, 0)):
            v = study.get(key, default)
            if not is_integer(v) or v < least:
                raise StudyConfigError(f"must be an integer >= {least}, got {v!r}", key=f"study.{key}")
            counts.append(v)
        kind, names, units, size = space_outline(data.get("space"))
        cats = data.get("categories")
        if not isinstance(cats, list) or not all(isinstance(c, Mapping) and isinstance(c.get("name"), str)
                                                 for c in cats) or len(cats) < 2:
            raise StudyConfigError(f"must be a list of at least 2 {{name, description}} tables, got {cats!r}",
                                   key="categories")
        return cls(name, kind, names, units, size, tuple(c["name"] for c in cats), *counts)
