r"""Action spaces: the settings a participant can be asked to try.

An action is a point ``x`` in ``R^d``, one coordinate per device parameter, always in the
experimenter's units (metres, seconds, degrees). Three kinds of space are provided:

- :class:`GridSpace`: the Cartesian product of regularly spaced parameter values (the
  paper's exoskeleton study and 3-D simulations);
- :class:`FiniteSpace`: an explicit list of ``N`` candidate actions (``N x d``);
- :class:`BoxSpace`: a continuous hyper-rectangle.

All share one interface (:class:`ActionSpace`): ``dim``, ``names``, ``units``, ``bounds``
(``2 x d``, user units), ``is_finite``, ``size``, ``candidates()`` (and ``candidates_at(index)``,
the actions of some indices only: a grid never lists its other actions), ``normalize`` /
``unnormalize`` to and from the unit cube ``[0, 1]^d`` (where models and synthetic
landscapes live), ``sample``, ``contains`` / ``index``, ``format`` and ``to_dict`` /
:func:`space_from_dict` (JSON-serialisable, used to store a study's configuration).

Tensors are ``float64`` unless the caller passes another floating dtype.

Example:
    >>> space = GridSpace([
    ...     Parameter("step length", 0.09, 0.18, num_values=10, units="m"),
    ...     Parameter("step duration", 0.85, 1.15, num_values=7, units="s"),
    ...     Parameter("pelvis roll", 5.5, 9.5, num_values=5, units="deg"),
    ...     Parameter("pelvis pitch", 10.5, 14.5, num_values=5, units="deg"),
    ... ])
    >>> space.size
    1750
    >>> space.format(space.candidates()[3])
    'step length = 0.09 m, step duration = 0.85 s, pelvis roll = 5.5 deg, pelvis pitch = 13.5 deg'
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from botorch.utils.transforms import normalize as _bt_normalize
from botorch.utils.transforms import unnormalize as _bt_unnormalize
from torch import Tensor

from roial_torch.checks import as_integer, as_number

__all__ = [
    "ActionSpace",
    "BoxSpace",
    "FiniteSpace",
    "GridSpace",
    "Parameter",
    "paper_gait_space",
    "space_from_dict",
    "unit_grid",
]

#: Default matching tolerance, as a fraction of each parameter's range.
DEFAULT_TOLERANCE = 1e-6
_STEP_RTOL = 1e-6


def _resolve_generator(generator: torch.Generator | int | None) -> torch.Generator | None:
    if generator is None or isinstance(generator, torch.Generator):
        return generator
    seed = as_integer(generator)  # an int, or a NumPy or torch integer holding one
    if seed is not None:
        g = torch.Generator()
        g.manual_seed(seed)
        return g
    raise TypeError(f"generator must be a torch.Generator, an int seed or None, got {generator!r}.")


def _finite_float(value: Any, what: str) -> float:
    number = as_number(value)  # a Python number, or a NumPy or torch scalar holding one
    if number is None:
        raise TypeError(f"{what} must be a number, got {value!r}.")
    value = number
    if not math.isfinite(value):
        raise ValueError(f"{what} must be finite, got {value!r}.")
    return value


def _decimals_for(values: Sequence[float], scale: float, cap: int = 6) -> int:
    """The fewest decimals (up to ``cap``) that print every value in ``values`` exactly."""
    tol = 1e-9 * max(scale, 1e-300)
    for k in range(cap + 1):
        if all(abs(round(v, k) - v) <= tol for v in values):
            return k
    return cap


@dataclass(frozen=True)
class Parameter:
    r"""One device parameter.

    Exactly one of ``num_values`` and ``step`` makes it a grid parameter with values
    ``lower, lower + step, ..., upper``; with neither it is continuous on ``[lower, upper]``.

    Args:
        name: Non-empty name, e.g. ``"step length"``.
        lower: Lowest value, in user units.
        upper: Highest value (``> lower``).
        num_values: Number of grid values (``>= 2``), end points included.
        step: Grid spacing; must divide ``upper - lower`` (relative tolerance 1e-6).
        units: Units shown to the experimenter (``"m"``, ``"deg"``, ...).

    Example:
        >>> Parameter("pelvis roll", 5.5, 9.5, step=1.0, units="deg").num_grid_values
        5
    """

    name: str
    lower: float
    upper: float
    num_values: int | None = None
    step: float | None = None
    units: str = ""

    def __init__(
        self,
        name: str,
        lower: float,
        upper: float,
        *,
        num_values: int | None = None,
        step: float | None = None,
        units: str = "",
    ) -> None:
        if not isinstance(name, str) or not name.strip():
            raise ValueError(f"Parameter name must be a non-empty string, got {name!r}.")
        if not isinstance(units, str):
            raise TypeError(f"Parameter {name!r}: units must be a string, got {units!r}.")
        lower = _finite_float(lower, f"Parameter {name!r}: lower")
        upper = _finite_float(upper, f"Parameter {name!r}: upper")
        if not lower < upper:
            raise ValueError(f"Parameter {name!r}: lower ({lower}) must be < upper ({upper}).")
        if num_values is not None and step is not None:
            raise ValueError(f"Parameter {name!r}: give num_values or step, not both.")
        if num_values is not None:
            count = as_integer(num_values)  # an int, or a NumPy or torch integer holding one
            if count is None:
                raise TypeError(f"Parameter {name!r}: num_values must be an integer, got {num_values!r}.")
            num_values = count
            if num_values < 2:
                raise ValueError(f"Parameter {name!r}: num_values must be >= 2, got {num_values}.")
        if step is not None:
            step = _finite_float(step, f"Parameter {name!r}: step")
            if step <= 0:
                raise ValueError(f"Parameter {name!r}: step must be > 0, got {step}.")
            ratio = (upper - lower) / step
            if abs(ratio - round(ratio)) > _STEP_RTOL * max(1.0, ratio) or round(ratio) < 1:
                raise ValueError(
                    f"Parameter {name!r}: step {step} does not divide the range "
                    f"[{lower}, {upper}] (range / step = {ratio:.9g})."
                )
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)
        object.__setattr__(self, "num_values", num_values)
        object.__setattr__(self, "step", step)
        object.__setattr__(self, "units", units)

    @property
    def is_discrete(self) -> bool:
        """Whether the parameter takes grid values only."""
        return self.num_values is not None or self.step is not None

    @property
    def num_grid_values(self) -> int | None:
        """Number of grid values, or ``None`` for a continuous parameter."""
        if self.num_values is not None:
            return self.num_values
        if self.step is not None:
            return int(round((self.upper - self.lower) / self.step)) + 1
        return None

    def values(self, *, dtype: torch.dtype = torch.float64, device: torch.device | None = None) -> Tensor:
        """The grid values, a ``num_grid_values`` tensor (error for a continuous parameter)."""
        n = self.num_grid_values
        if n is None:
            raise ValueError(f"Parameter {self.name!r} is continuous: it has no list of values.")
        # linspace leaves rounding noise (0.16999999999999998 for 0.17): keep 12
        # significant digits so stored and exported actions read as the grid's values
        grid = torch.linspace(self.lower, self.upper, n, dtype=torch.float64).tolist()
        return torch.tensor([float(f"{v:.12g}") for v in grid], dtype=dtype, device=device)

    @property
    def decimals(self) -> int:
        """Decimals used by :meth:`format_value` (exact for grid values)."""
        if self.is_discrete:
            return _decimals_for(self.values().tolist(), self.upper - self.lower)
        return max(0, 2 - math.floor(math.log10(self.upper - self.lower)))

    def format_value(self, value: float) -> str:
        """``"name = value units"``."""
        text = f"{self.name} = {float(value):.{self.decimals}f}"
        return f"{text} {self.units}" if self.units else text

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable description (only the fields that were given)."""
        d: dict[str, Any] = {"name": self.name, "lower": self.lower, "upper": self.upper}
        if self.num_values is not None:
            d["num_values"] = self.num_values
        if self.step is not None:
            d["step"] = self.step
        if self.units:
            d["units"] = self.units
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Parameter:
        """Inverse of :meth:`to_dict`; unknown keys are errors."""
        if not isinstance(d, Mapping):
            raise TypeError(f"A parameter must be a table/dict, got {d!r}.")
        allowed = {"name", "lower", "upper", "num_values", "step", "units"}
        unknown = sorted(set(d) - allowed)
        if unknown:
            raise ValueError(f"Parameter {d.get('name', '?')!r}: unknown key(s) {unknown}; allowed: {sorted(allowed)}.")
        missing = [k for k in ("name", "lower", "upper") if k not in d]
        if missing:
            raise ValueError(f"Parameter {d.get('name', '?')!r}: missing key(s) {missing}.")
        return cls(
            d["name"],
            d["lower"],
            d["upper"],
            num_values=d.get("num_values"),
            step=d.get("step"),
            units=d.get("units", ""),
        )


def _check_names(names: Sequence[str]) -> tuple[str, ...]:
    names = tuple(names)
    if not names:
        raise ValueError("An action space needs at least one parameter.")
    for n in names:
        if not isinstance(n, str) or not n.strip():
            raise ValueError(f"Parameter names must be non-empty strings, got {n!r}.")
    seen: set[str] = set()
    for n in names:
        if n in seen:
            raise ValueError(f"Parameter names must be unique; {n!r} appears more than once.")
        seen.add(n)
    return names


class ActionSpace:
    """Common interface of the action spaces (see the module docstring)."""

    names: tuple[str, ...]
    units: tuple[str, ...]

    # -- shape ---------------------------------------------------------------------------
    @property
    def dim(self) -> int:
        """Number of parameters ``d``."""
        return len(self.names)

    @property
    def bounds(self) -> Tensor:
        """``2 x d`` float64 tensor: lower then upper bounds, in user units."""
        return self._bounds.clone()

    @property
    def is_finite(self) -> bool:
        """Whether the space is a finite set of actions."""
        raise NotImplementedError

    @property
    def size(self) -> int | None:
        """Number of actions, or ``None`` for a continuous space."""
        raise NotImplementedError

    def candidates(self) -> Tensor:
        """All actions, ``N x d`` float64 (user units). Finite spaces only."""
        raise TypeError(
            f"{type(self).__name__} is continuous: it has no finite list of candidates "
            "(use sample(n) to draw random actions)."
        )

    def candidates_at(self, index: Any) -> Tensor:
        """The actions with the given indices, ``k x d`` float64 (user units). Finite spaces only.

        Equal to ``candidates()[index]`` value for value; a :class:`GridSpace` computes them
        from the indices without listing the other actions, so a huge grid can be scored by
        blocks of its index range (``candidates_at(range(start, stop))``).

        Args:
            index: ``k`` integer indices into :meth:`candidates`, in ``0 .. size - 1`` (a long
                tensor, a sequence of ints or a ``range``).

        Returns:
            A ``k x d`` float64 tensor.

        Raises:
            TypeError: for a continuous space or non-integer indices.
            ValueError: for indices that are not one-dimensional.
            IndexError: for an index outside ``0 .. size - 1``.
        """
        if not self.is_finite:
            raise TypeError(f"{type(self).__name__} is continuous: its actions have no index.")
        return self.candidates()[self._check_index(index)]

    def _check_index(self, index: Any) -> Tensor:
        """``index`` as a one-dimensional long tensor within ``0 .. size - 1``."""
        if isinstance(index, range):
            index = torch.arange(index.start, index.stop, index.step, dtype=torch.long)
        elif not isinstance(index, Tensor):
            index = torch.as_tensor(index)
            if index.numel() == 0:
                index = index.long()
        if index.dtype == torch.bool or index.is_floating_point() or index.is_complex():
            raise TypeError(f"indices must be integers, got dtype {index.dtype}.")
        if index.dim() != 1:
            raise ValueError(f"indices must be one-dimensional (k), got shape {tuple(index.shape)}.")
        index = index.long()
        if index.numel() and (int(index.min()) < 0 or int(index.max()) >= self.size):
            bad = index[(index < 0) | (index >= self.size)]
            raise IndexError(
                f"index {int(bad[0])} is outside the {type(self).__name__}'s 0 .. {self.size - 1}."
            )
        return index

    # -- coordinates -----------------------------------------------------------------
    def _as_tensor(self, X: Any) -> Tensor:
        if isinstance(X, Tensor):
            if not X.is_floating_point():
                X = X.to(torch.float64)
        else:
            X = torch.as_tensor(X, dtype=torch.float64)
        if X.ndim == 0 or X.shape[-1] != self.dim:
            raise ValueError(
                f"Expected actions with {self.dim} coordinates ({', '.join(self.names)}), "
                f"got a tensor of shape {tuple(X.shape)}."
            )
        return X

    def normalize(self, X: Any) -> Tensor:
        """Map actions ``... x d`` in user units to the unit cube ``[0, 1]^d``."""
        X = self._as_tensor(X)
        return _bt_normalize(X, self._bounds.to(X))

    def unnormalize(self, U: Any) -> Tensor:
        """Map unit-cube points ``... x d`` to user units (inverse of :meth:`normalize`)."""
        U = self._as_tensor(U)
        return _bt_unnormalize(U, self._bounds.to(U))

    # -- membership ------------------------------------------------------------------
    def contains(self, x: Any, *, tol: float = DEFAULT_TOLERANCE) -> bool | Tensor:
        """Whether ``x`` is an action of the space.

        Args:
            x: One action ``d`` (returns a ``bool``) or a batch ``n x d`` (returns a ``n``
                bool tensor), user units.
            tol: Matching tolerance as a fraction of each parameter's range.
        """
        X = self._as_tensor(x)
        if X.ndim > 2:
            raise ValueError(f"contains expects a d or n x d tensor, got shape {tuple(X.shape)}.")
        inside = self._contains(X.reshape(-1, self.dim), tol)
        return bool(inside[0]) if X.ndim == 1 else inside

    def _contains(self, X: Tensor, tol: float) -> Tensor:
        raise NotImplementedError

    def index(self, x: Any, *, tol: float = DEFAULT_TOLERANCE) -> int | Tensor:
        """Index of ``x`` in :meth:`candidates` (finite spaces only).

        Args:
            x: One action ``d`` (returns an ``int``) or ``n x d`` (returns a ``n`` long tensor).
            tol: Matching tolerance as a fraction of each parameter's range.

        Raises:
            ValueError: if an action is not in the space (the message shows it).
        """
        raise TypeError(f"{type(self).__name__} is continuous: its actions have no index.")

    def _not_in_space(self, X: Tensor, bad: Tensor) -> ValueError:
        i = int(torch.nonzero(bad)[0])
        return ValueError(f"Action ({self._describe(X[i])}) is not in the {type(self).__name__}.")

    def _describe(self, x: Tensor) -> str:
        return ", ".join(f"{n} = {float(v):.10g}" for n, v in zip(self.names, x.tolist()))

    # -- sampling --------------------------------------------------------------------
    def sample(self, n: int, *, generator: torch.Generator | int | None = None) -> Tensor:
        """Draw ``n`` uniformly random actions, ``n x d`` float64, user units.

        Finite spaces draw ``n`` distinct candidates without replacement.
        """
        raise NotImplementedError

    # -- text and serialisation ------------------------------------------------------
    def format(self, x: Any) -> str:
        """Human-readable action: ``"step length = 0.12 m, step duration = 1.00 s"``."""
        X = self._as_tensor(x)
        if X.ndim != 1:
            raise ValueError(f"format expects a single action of shape ({self.dim},), got {tuple(X.shape)}.")
        parts = []
        for name, unit, dec, v in zip(self.names, self.units, self._decimals(), X.tolist()):
            text = f"{name} = {v:.{dec}f}"
            parts.append(f"{text} {unit}" if unit else text)
        return ", ".join(parts)

    def _decimals(self) -> list[int]:
        raise NotImplementedError

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable description; :func:`space_from_dict` inverts it."""
        raise NotImplementedError

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ActionSpace):
            return NotImplemented
        return type(self) is type(other) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:  # spaces are immutable
        return hash(repr(self.to_dict()))


class _ParameterSpace(ActionSpace):
    def __init__(self, parameters: Sequence[Parameter]) -> None:
        parameters = tuple(parameters)
        for p in parameters:
            if not isinstance(p, Parameter):
                raise TypeError(f"Expected Parameter objects, got {p!r}.")
        self.parameters = parameters
        self.names = _check_names([p.name for p in parameters])
        self.units = tuple(p.units for p in parameters)
        self._bounds = torch.tensor(
            [[p.lower for p in parameters], [p.upper for p in parameters]], dtype=torch.float64
        )

    def _decimals(self) -> list[int]:
        return [p.decimals for p in self.parameters]

    def __repr__(self) -> str:
        return f"{type(self).__name__}({list(self.parameters)!r})"


class GridSpace(_ParameterSpace):
    r"""Cartesian product of grid parameters.

    Candidates are ordered with the first parameter varying slowest (``indexing="ij"``):
    the index of the action with per-parameter value indices ``(i_1, ..., i_d)`` is
    :math:`\sum_k i_k \prod_{l > k} n_l`.

    Args:
        parameters: Grid parameters (each with ``num_values`` or ``step``).
    """

    def __init__(self, parameters: Sequence[Parameter]) -> None:
        super().__init__(parameters)
        for p in self.parameters:
            if not p.is_discrete:
                raise ValueError(
                    f"GridSpace: parameter {p.name!r} is continuous; give it num_values or step "
                    "(or use BoxSpace)."
                )
        self.shape = tuple(p.num_grid_values for p in self.parameters)
        self._values = [p.values() for p in self.parameters]
        strides = []
        s = 1
        for n in reversed(self.shape):
            strides.append(s)
            s *= n
        self._strides = torch.tensor(list(reversed(strides)), dtype=torch.long)
        self._size = s
        self._candidates: Tensor | None = None

    @property
    def is_finite(self) -> bool:
        return True

    @property
    def size(self) -> int:
        return self._size

    def values(self, name_or_index: str | int) -> Tensor:
        """The grid values of one parameter."""
        i = self.names.index(name_or_index) if isinstance(name_or_index, str) else name_or_index
        return self._values[i].clone()

    def candidates(self) -> Tensor:
        if self._candidates is None:
            grids = torch.meshgrid(*self._values, indexing="ij")
            self._candidates = torch.stack([g.reshape(-1) for g in grids], dim=-1)
        return self._candidates.clone()

    def candidates_at(self, index: Any) -> Tensor:
        # per-parameter value indices of the flat indices, the inverse of index(): the same
        # values as candidates()[index], without the meshgrid of all actions
        index = self._check_index(index)
        digits = (index.unsqueeze(-1) // self._strides) % torch.tensor(self.shape, dtype=torch.long)
        if index.numel() == 0:
            return torch.zeros(0, self.dim, dtype=torch.float64)
        return torch.stack([self._values[k][digits[:, k]] for k in range(self.dim)], dim=-1)

    def _value_indices(self, X: Tensor, tol: float) -> tuple[Tensor, Tensor]:
        """Per-parameter nearest value index ``n x d`` and whether all match within tol."""
        X = X.to(torch.float64)
        idx = []
        ok = torch.ones(X.shape[0], dtype=torch.bool, device=X.device)
        for k, (p, n) in enumerate(zip(self.parameters, self.shape)):
            t = (X[:, k] - p.lower) / (p.upper - p.lower) * (n - 1)
            i = torch.round(t).clamp(0, n - 1)
            ok &= (t - i).abs() <= tol * (n - 1)
            idx.append(i.long())
        return torch.stack(idx, dim=-1), ok

    def _contains(self, X: Tensor, tol: float) -> Tensor:
        return self._value_indices(X, tol)[1]

    def index(self, x: Any, *, tol: float = DEFAULT_TOLERANCE) -> int | Tensor:
        X = self._as_tensor(x)
        if X.ndim > 2:
            raise ValueError(f"index expects a d or n x d tensor, got shape {tuple(X.shape)}.")
        flat = X.reshape(-1, self.dim)
        idx, ok = self._value_indices(flat, tol)
        if not bool(ok.all()):
            i = int(torch.nonzero(~ok)[0])
            wrong = []
            for k, p in enumerate(self.parameters):
                _, ok_k = GridSpace([p])._value_indices(flat[i : i + 1, k : k + 1], tol)
                if not bool(ok_k[0]):
                    vals = ", ".join(f"{v:.{p.decimals}f}" for v in p.values().tolist())
                    wrong.append(f"{p.name} = {float(flat[i, k]):.10g} is not one of its values ({vals})")
            raise ValueError(f"Action ({self._describe(flat[i])}) is not in the GridSpace: " + "; ".join(wrong) + ".")
        out = (idx.cpu() * self._strides).sum(-1)
        return int(out[0]) if X.ndim == 1 else out

    def sample(self, n: int, *, generator: torch.Generator | int | None = None) -> Tensor:
        if n > self.size:
            raise ValueError(f"Cannot draw {n} distinct actions from a space of {self.size}.")
        g = _resolve_generator(generator)
        flat = torch.randperm(self.size, generator=g)[:n]
        idx = (flat.unsqueeze(-1) // self._strides) % torch.tensor(self.shape)
        return torch.stack([self._values[k][idx[:, k]] for k in range(self.dim)], dim=-1)

    def to_dict(self) -> dict[str, Any]:
        return {"type": "grid", "parameters": [p.to_dict() for p in self.parameters]}


class BoxSpace(_ParameterSpace):
    """Continuous hyper-rectangle ``[lower_1, upper_1] x ... x [lower_d, upper_d]``.

    Args:
        parameters: Continuous parameters (neither ``num_values`` nor ``step``).
    """

    def __init__(self, parameters: Sequence[Parameter]) -> None:
        super().__init__(parameters)
        for p in self.parameters:
            if p.is_discrete:
                raise ValueError(
                    f"BoxSpace: parameter {p.name!r} has grid values; use GridSpace, or drop "
                    "num_values/step for a continuous parameter."
                )

    @property
    def is_finite(self) -> bool:
        return False

    @property
    def size(self) -> None:
        return None

    def _contains(self, X: Tensor, tol: float) -> Tensor:
        U = _bt_normalize(X, self._bounds.to(X))
        return ((U >= -tol) & (U <= 1 + tol)).all(dim=-1)

    def sample(self, n: int, *, generator: torch.Generator | int | None = None) -> Tensor:
        g = _resolve_generator(generator)
        U = torch.rand(n, self.dim, generator=g, dtype=torch.float64)
        return _bt_unnormalize(U, self._bounds)

    def to_dict(self) -> dict[str, Any]:
        return {"type": "box", "parameters": [p.to_dict() for p in self.parameters]}


class FiniteSpace(ActionSpace):
    """An explicit set of ``N`` distinct candidate actions.

    Args:
        points: ``N x d`` candidate actions in user units.
        names: ``d`` unique parameter names.
        units: ``d`` unit strings (default: none).
        bounds: Optional ``2 x d`` bounds used by :meth:`normalize` (default: the per-column
            minimum and maximum of ``points``; a constant column gets ``value +- 0.5``).

    Example:
        >>> space = FiniteSpace([[0.1, 1.0], [0.2, 0.9]], names=["length", "duration"], units=["m", "s"])
        >>> space.index([0.2, 0.9])
        1
    """

    def __init__(
        self,
        points: Any,
        *,
        names: Sequence[str],
        units: Sequence[str] | None = None,
        bounds: Any = None,
    ) -> None:
        P = torch.as_tensor(points, dtype=torch.float64).clone()
        if P.ndim != 2 or P.shape[0] < 1:
            raise ValueError(f"FiniteSpace points must be an N x d array with N >= 1, got shape {tuple(P.shape)}.")
        if not torch.isfinite(P).all():
            raise ValueError("FiniteSpace points must be finite.")
        self.names = _check_names(names)
        if len(self.names) != P.shape[1]:
            raise ValueError(f"FiniteSpace: {len(self.names)} names for points with {P.shape[1]} columns.")
        units = tuple(units) if units is not None else ("",) * P.shape[1]
        if len(units) != P.shape[1] or not all(isinstance(u, str) for u in units):
            raise ValueError(f"FiniteSpace: units must be {P.shape[1]} strings, got {units!r}.")
        self.units = units
        if bounds is None:
            lo, hi = P.min(0).values, P.max(0).values
            flat = hi <= lo
            lo, hi = torch.where(flat, lo - 0.5, lo), torch.where(flat, hi + 0.5, hi)
            B = torch.stack([lo, hi])
            self._explicit_bounds = False
        else:
            B = torch.as_tensor(bounds, dtype=torch.float64).clone()
            if B.shape != (2, P.shape[1]) or not bool((B[0] < B[1]).all()):
                raise ValueError(f"FiniteSpace bounds must be 2 x {P.shape[1]} with lower < upper, got {B.tolist()}.")
            if not bool(((P >= B[0]) & (P <= B[1])).all()):
                raise ValueError("FiniteSpace: some points lie outside the given bounds.")
            self._explicit_bounds = True
        self._bounds = B
        self._points = P
        U = _bt_normalize(P, B)
        if P.shape[0] > 1:
            D = torch.cdist(U, U, p=float("inf"))
            D.fill_diagonal_(float("inf"))
            close = D <= 1e-9
            if bool(close.any()):
                i, j = [int(v) for v in torch.nonzero(close)[0]]
                raise ValueError(f"FiniteSpace: points {i} and {j} are the same action ({self._describe(P[i])}).")
        self._unit_points = U

    @property
    def is_finite(self) -> bool:
        return True

    @property
    def size(self) -> int:
        return self._points.shape[0]

    def candidates(self) -> Tensor:
        return self._points.clone()

    def candidates_at(self, index: Any) -> Tensor:
        return self._points[self._check_index(index)]

    def _match(self, X: Tensor, tol: float) -> tuple[Tensor, Tensor]:
        U = _bt_normalize(X.to(torch.float64), self._bounds.to(X.device))
        D = torch.cdist(U, self._unit_points.to(X.device), p=float("inf"))
        d, i = D.min(dim=-1)
        return i, d <= tol

    def _contains(self, X: Tensor, tol: float) -> Tensor:
        return self._match(X, tol)[1]

    def index(self, x: Any, *, tol: float = DEFAULT_TOLERANCE) -> int | Tensor:
        X = self._as_tensor(x)
        if X.ndim > 2:
            raise ValueError(f"index expects a d or n x d tensor, got shape {tuple(X.shape)}.")
        flat = X.reshape(-1, self.dim)
        i, ok = self._match(flat, tol)
        if not bool(ok.all()):
            raise self._not_in_space(flat, ~ok)
        return int(i[0]) if X.ndim == 1 else i.cpu()

    def sample(self, n: int, *, generator: torch.Generator | int | None = None) -> Tensor:
        if n > self.size:
            raise ValueError(f"Cannot draw {n} distinct actions from a space of {self.size}.")
        g = _resolve_generator(generator)
        return self._points[torch.randperm(self.size, generator=g)[:n]].clone()

    def _decimals(self) -> list[int]:
        return [
            _decimals_for(self._points[:, k].tolist(), float(self._bounds[1, k] - self._bounds[0, k]))
            for k in range(self.dim)
        ]

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "type": "finite",
            "names": list(self.names),
            "units": list(self.units),
            "points": self._points.tolist(),
        }
        if self._explicit_bounds:
            d["bounds"] = self._bounds.tolist()
        return d

    def __repr__(self) -> str:
        return f"FiniteSpace(<{self.size} points>, names={list(self.names)!r}, units={list(self.units)!r})"


def space_from_dict(d: Mapping[str, Any]) -> ActionSpace:
    """Rebuild a space from :meth:`ActionSpace.to_dict` output.

    Raises:
        ValueError: naming the unknown type or key, or the invalid parameter.
    """
    if not isinstance(d, Mapping):
        raise TypeError(f"A space description must be a dict, got {d!r}.")
    kind = d.get("type")
    if kind in ("grid", "box"):
        unknown = sorted(set(d) - {"type", "parameters"})
        if unknown:
            raise ValueError(f"{kind} space: unknown key(s) {unknown}; allowed: ['parameters', 'type'].")
        params = d.get("parameters")
        if not isinstance(params, Sequence) or isinstance(params, str) or not params:
            raise ValueError(f"{kind} space: 'parameters' must be a non-empty list of parameters.")
        parameters = [Parameter.from_dict(p) for p in params]
        return GridSpace(parameters) if kind == "grid" else BoxSpace(parameters)
    if kind == "finite":
        allowed = {"type", "names", "units", "points", "bounds"}
        unknown = sorted(set(d) - allowed)
        if unknown:
            raise ValueError(f"finite space: unknown key(s) {unknown}; allowed: {sorted(allowed)}.")
        for key in ("names", "points"):
            if key not in d:
                raise ValueError(f"finite space: missing key {key!r}.")
        return FiniteSpace(d["points"], names=d["names"], units=d.get("units"), bounds=d.get("bounds"))
    raise ValueError(f"Unknown space type {kind!r}; expected 'grid', 'finite' or 'box'.")


def paper_gait_space() -> GridSpace:
    """The paper's 4-D exoskeleton gait grid (1,750 actions).

    Step length 0.09-0.18 m in 10 values, step duration 0.85-1.15 s in 7, pelvis roll
    5.5-9.5 deg in 5, pelvis pitch 10.5-14.5 deg in 5.
    """
    return GridSpace(
        [
            Parameter("step length", 0.09, 0.18, num_values=10, units="m"),
            Parameter("step duration", 0.85, 1.15, num_values=7, units="s"),
            Parameter("pelvis roll", 5.5, 9.5, num_values=5, units="deg"),
            Parameter("pelvis pitch", 10.5, 14.5, num_values=5, units="deg"),
        ]
    )


def unit_grid(dim: int, num_values: int) -> GridSpace:
    """A regular grid on ``[0, 1]^dim`` with ``num_values`` per axis, parameters ``x1..xd``.

    ``unit_grid(3, 20)`` is the paper's 3-D simulation grid (8,000 actions).
    """
    count = as_integer(dim)
    if count is None or count < 1:
        raise ValueError(f"dim must be a positive int, got {dim!r}.")
    return GridSpace([Parameter(f"x{k + 1}", 0.0, 1.0, num_values=num_values) for k in range(count)])
