r"""Simulated participants answering ordinal and preference queries from a true utility.

A :class:`SimulatedUser` holds a true utility ``f`` (a callable on ``n x d`` tensors, e.g. a
:mod:`roial_torch.simulation.landscapes` landscape), true thresholds
``-inf = b_0 < b_1 < ... < b_{r-1} < b_r = +inf`` and answers

- ordinal queries with :math:`P(y \mid f) = g((b_{y+1} - f)/c_o) - g((b_y - f)/c_o)`,
  ``y in {0, ..., r-1}`` (label 0 is the region of avoidance);
- preference queries "is ``x`` better than the previous action ``x'``?" with
  :math:`P(x \succ x') = g((f(x) - f(x'))/c_p)`,

with ``g`` the logistic sigmoid (``link="logit"``) or the standard normal CDF
(``link="probit"``). Noise levels are in the utility's own units. A noise of 0 is the
noiseless limit: the true label, and the truly better action (a tie is a coin flip).

**Default thresholds.** As in the paper's simulations, thresholds sit at fixed fractions of
the utility's range ``[min, max]`` measured on ``reference_points``:
``b_j = min + q_j (max - min)``. For ``r = 5`` the paper's fractions are
``q = (0.33, 0.53, 0.68, 0.81)`` (``b_1`` at 0.33, then gaps 0.20, 0.15, 0.13). For other
``r`` the same curve is resampled: ``q_1 = 0.33`` always (so the region of avoidance is the
same bottom third of the range whatever ``r``), and for ``r >= 3`` the ``r - 1`` fractions are
the piecewise-linear interpolation of the points ``(t, q) = (0, 0.33), (1/3, 0.53),
(2/3, 0.68), (1, 0.81)`` at ``t = 0, 1/(r-2), ..., 1``. This reproduces ``r = 5`` exactly,
keeps the top category the best ~19% of the range, and keeps the paper's decreasing gaps
(``r = 3``: 0.33, 0.81; ``r = 4``: 0.33, 0.605, 0.81).

**Reference points.** When ``reference_points`` is not given: the candidates of a finite
``space`` (evaluated a block of its index range at a time, never all at once, so a 10^6-action
grid costs no more memory than one block); otherwise 10,000 uniform points of ``[0, 1]^d`` (or
of the ``space``'s box) drawn with a fixed seed (``d`` from ``utility.dim``).

Answers are drawn from the user's own ``torch.Generator`` seeded with ``seed``: the same seed
and the same sequence of calls give the same answers.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor

from roial_torch.checks import is_integer
from roial_torch.likelihoods.links import cdf, validate_link
from roial_torch.likelihoods.ordinal import noiseless_labels

__all__ = ["PAPER_THRESHOLD_FRACTIONS", "SimulatedUser", "default_threshold_fractions"]

#: The paper's threshold fractions for 5 categories.
PAPER_THRESHOLD_FRACTIONS = (0.33, 0.53, 0.68, 0.81)
#: Actions whose utility is evaluated at once when the range of the utility is measured.
_RANGE_BLOCK = 65_536


def default_threshold_fractions(num_categories: int) -> tuple[float, ...]:
    """Fractions ``q_1 < ... < q_{r-1}`` of the range at which default thresholds sit.

    See the module docstring; ``default_threshold_fractions(5) == (0.33, 0.53, 0.68, 0.81)``.
    """
    r = num_categories
    if not is_integer(r) or r < 2:
        raise ValueError(f"num_categories must be an int >= 2, got {num_categories!r}.")
    if r == 2:
        return (PAPER_THRESHOLD_FRACTIONS[0],)
    knots = torch.tensor(PAPER_THRESHOLD_FRACTIONS, dtype=torch.float64)
    t = torch.linspace(0, 1, r - 1, dtype=torch.float64) * 3  # position on the 4 knots
    lo = t.floor().clamp(max=2).long()
    w = t - lo
    q = knots[lo] * (1 - w) + knots[lo + 1] * w
    return tuple(round(v, 12) for v in q.tolist())


def _float64(X: Any) -> Tensor:
    """A tensor keeps its floating dtype; integers and sequences (tuples of floats) become float64."""
    if torch.is_tensor(X):
        return X if X.is_floating_point() else X.to(torch.float64)
    return torch.as_tensor(X, dtype=torch.float64)


class SimulatedUser:
    r"""A synthetic participant with a true utility, thresholds and response noise.

    Args:
        utility: Callable mapping ``n x d`` actions to ``n`` utilities. Unless ``space`` is
            given it receives the actions as passed (unit-cube coordinates for the landscapes).
        num_categories: Number of ordinal categories ``r``.
        thresholds: ``r - 1`` increasing true thresholds; default: fractions of the range
            (module docstring).
        ordinal_noise: ``c_o >= 0`` (the paper's simulated users: 0.1-0.3; 0: noiseless labels).
        preference_noise: ``c_p >= 0`` (the paper's simulated users: 0.02-0.06; 0: noiseless
            preferences).
        link: ``"logit"`` or ``"probit"``.
        seed: Seed of the answer generator.
        reference_points: ``m x d`` actions on which the range ``[min, max]`` of the utility
            is measured for the default thresholds (in the same coordinates as queries).
        space: Optional :class:`roial_torch.spaces.ActionSpace`; if given, queries are in its
            user units and are normalised to ``[0, 1]^d`` before calling ``utility``.

    Example:
        >>> from roial_torch.simulation import GPPriorLandscape
        >>> from roial_torch.spaces import unit_grid
        >>> space = unit_grid(3, 20)
        >>> user = SimulatedUser(GPPriorLandscape(3, seed=4), reference_points=space.candidates())
        >>> user.label(torch.tensor([0.5, 0.5, 0.5], dtype=torch.float64)) in range(5)
        True
    """

    def __init__(
        self,
        utility: Callable[[Tensor], Tensor],
        *,
        num_categories: int = 5,
        thresholds: Sequence[float] | Tensor | None = None,
        ordinal_noise: float = 0.1,
        preference_noise: float = 0.02,
        link: str = "logit",
        seed: int = 0,
        reference_points: Tensor | None = None,
        space: Any = None,
    ) -> None:
        if not callable(utility):
            raise TypeError(f"utility must be callable, got {utility!r}.")
        if not is_integer(num_categories) or num_categories < 2:
            raise ValueError(f"num_categories must be an int >= 2, got {num_categories!r}.")
        for name, c in (("ordinal_noise", ordinal_noise), ("preference_noise", preference_noise)):
            if not float(c) >= 0 or not math.isfinite(float(c)):
                raise ValueError(f"{name} must be a finite number >= 0, got {c!r}.")
        self.utility = utility
        self.space = space
        self.num_categories = num_categories
        self.ordinal_noise = float(ordinal_noise)
        self.preference_noise = float(preference_noise)
        self.link = validate_link(link)
        self.seed = seed
        self.generator = torch.Generator()
        self.generator.manual_seed(seed)

        if thresholds is None:
            self.range = self._utility_range(reference_points)
            lo, hi = self.range
            q = torch.tensor(default_threshold_fractions(num_categories), dtype=torch.float64)
            b = lo + q * (hi - lo)
        else:
            b = torch.as_tensor(thresholds, dtype=torch.float64).reshape(-1).clone()
            self.range = None
        if b.numel() != num_categories - 1:
            raise ValueError(f"{num_categories} categories need {num_categories - 1} thresholds, got {b.numel()}.")
        if not bool(torch.isfinite(b).all()) or not bool((b[1:] > b[:-1]).all()):
            raise ValueError(f"thresholds must be finite and strictly increasing, got {b.tolist()}.")
        self.thresholds = b

    def _utility_range(self, reference_points: Tensor | None) -> tuple[float, float]:
        """``(min, max)`` of the utility over the reference points, a block at a time (a finite
        space's actions are made by blocks of its index range, never all at once)."""
        if reference_points is None and self.space is not None and self.space.is_finite:
            size = self.space.size
            blocks = (self.space.candidates_at(range(a, min(a + _RANGE_BLOCK, size)))
                      for a in range(0, size, _RANGE_BLOCK))
        else:
            R = self._reference_points(reference_points)
            blocks = (R[a:a + _RANGE_BLOCK] for a in range(0, R.shape[0], _RANGE_BLOCK))
        lo, hi = math.inf, -math.inf
        for X in blocks:
            f = self.f(X)
            lo, hi = min(lo, float(f.min())), max(hi, float(f.max()))
        return lo, hi

    def _reference_points(self, reference_points: Tensor | None) -> Tensor:
        if reference_points is not None:
            return torch.as_tensor(reference_points, dtype=torch.float64)
        if self.space is not None:
            if self.space.is_finite:
                return self.space.candidates()
            return self.space.sample(10_000, generator=0)
        dim = getattr(self.utility, "dim", None)
        if dim is None:
            raise ValueError("Cannot infer the utility's input dimension: pass reference_points (or thresholds).")
        g = torch.Generator()
        g.manual_seed(12345)
        return torch.rand(10_000, dim, generator=g, dtype=torch.float64)

    # -- noiseless quantities --------------------------------------------------------
    def f(self, X: Tensor) -> Tensor:
        """True utilities of ``n x d`` (or ``d``) actions (tensors, or sequences read as float64)."""
        X = _float64(X)
        if self.space is not None:
            X = self.space.normalize(X)
        return self.utility(X)

    def true_label(self, X: Tensor) -> Tensor:
        """Noiseless labels ``n`` (long): ``y`` such that ``b_y <= f(x) < b_{y+1}``."""
        return self._bucket(self.f(X))

    def _bucket(self, f: Tensor) -> Tensor:
        return noiseless_labels(f.to(torch.float64), self.thresholds)

    def in_region_of_avoidance(self, X: Tensor) -> Tensor:
        """Whether the true label is 0 (the region of avoidance), ``n`` bool."""
        return self.true_label(X) == 0

    def label_probabilities(self, X: Tensor) -> Tensor:
        """``P(y | f(x))`` for every category, ``n x r``."""
        f = self.f(X).to(torch.float64)
        if self.ordinal_noise == 0:
            return torch.nn.functional.one_hot(self._bucket(f), self.num_categories).to(torch.float64)
        inf = torch.tensor([float("inf")], dtype=torch.float64, device=f.device)
        b = torch.cat([-inf, self.thresholds.to(f.device), inf])
        z = (b - f.unsqueeze(-1)) / self.ordinal_noise
        G = cdf(z, self.link)
        return (G[..., 1:] - G[..., :-1]).clamp_min(0)

    def preference_probability(self, x: Tensor, previous: Tensor) -> Tensor:
        """``P(x preferred to previous) = g((f(x) - f(previous)) / c_p)``."""
        diff = (self.f(x) - self.f(previous)).to(torch.float64)
        if self.preference_noise == 0:
            return (torch.sign(diff) + 1) / 2
        return cdf(diff / self.preference_noise, self.link)

    # -- noisy answers ---------------------------------------------------------------
    def label(self, x: Tensor) -> int | Tensor:
        """A noisy ordinal label: an ``int`` for one action ``d``, a ``n`` long tensor for ``n x d``."""
        x = _float64(x)
        single = x.ndim == 1
        P = self.label_probabilities(x.reshape(-1, x.shape[-1]))
        y = torch.multinomial(P.cpu(), 1, generator=self.generator).squeeze(-1)
        return int(y[0]) if single else y

    def prefer(self, x: Tensor, previous: Tensor) -> bool | Tensor:
        """``True`` if ``x`` is preferred to ``previous`` (sampled); a bool tensor for batches."""
        x = _float64(x)
        single = x.ndim == 1
        p = self.preference_probability(x.reshape(-1, x.shape[-1]), _float64(previous).reshape(-1, x.shape[-1]))
        u = torch.rand(p.shape, generator=self.generator, dtype=torch.float64)
        out = u < p.cpu()
        return bool(out[0]) if single else out

    def answer(self, x: Tensor, previous: Tensor | None = None) -> tuple[int, str | None]:
        """The answers to one trial, in the form ``ROIAL.observe`` takes them.

        Args:
            x: The action tried (``d``).
            previous: The previous trial's action, or ``None`` on the first trial.

        Returns:
            ``(label, preference)``: a noisy ordinal label and ``"better"`` / ``"worse"``
            (sampled) compared with ``previous``; ``None`` without a previous action, and when
            ``x`` is ``previous`` (an action cannot be compared with itself, and the loop
            refuses such a preference). The preference is drawn in either case, so that the
            answers of later trials do not depend on whether an action was repeated.
        """
        label = self.label(x)
        if previous is None:
            return label, None
        better = self.prefer(x, previous)
        if torch.equal(_float64(x).reshape(-1), _float64(previous).reshape(-1)):
            return label, None
        return label, "better" if better else "worse"

    def __repr__(self) -> str:
        return (
            f"SimulatedUser(num_categories={self.num_categories}, thresholds={[round(v, 4) for v in self.thresholds.tolist()]}, "
            f"ordinal_noise={self.ordinal_noise}, preference_noise={self.preference_noise}, link={self.link!r}, seed={self.seed})"
        )
