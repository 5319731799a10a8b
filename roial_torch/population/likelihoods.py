r"""Likelihoods whose thresholds and noise are those of each answer's participant.

People use a label scale differently: each participant ``p`` of a population has their own
thresholds :math:`b_{p,1} < \dots < b_{p,r-1}`, ordinal noise :math:`c_{o,p}` and preference
noise :math:`c_{p,p}`, and an answer is judged with those of the participant who gave it:

.. math::
    P(y \mid f, p) = g\left(\frac{b_{p,y+1} - f}{c_{o,p}}\right) - g\left(\frac{b_{p,y} - f}{c_{o,p}}\right),
    \qquad P(x_w \succ x_l \mid f, p) = g\left(\frac{f(x_w) - f(x_l)}{c_{p,p}}\right).

:class:`ParticipantOrdinalLikelihood` and :class:`ParticipantPreferenceLikelihood` hold the
``P`` participants' values (one raw parameter per hyperparameter, of leading size ``P``) and
their :class:`~roial_torch.population.PopulationPrior`\ s, and evaluate elementwise with a
``participants`` tensor beside the utilities. The library's solver and evidence
(:mod:`roial_torch.models.laplace`, :class:`~roial_torch.mlls.LaplaceMarginalLogLikelihood`)
call a likelihood with the utilities of the labelled datapoints (in the order of the
feedback) and no participants; :meth:`ParticipantOrdinalLikelihood.bind` gives the view that
does: the same likelihood with the participants of a model's feedback fixed, which follows
:class:`~roial_torch.likelihoods.OrdinalLikelihoodLike` (``num_categories``,
``log_likelihood(f, labels)``, ``derivatives(f, labels)``, ``check_labels``), so the solver is
unchanged. A bound view refuses utilities of another length: it belongs to one feedback.

With every participant's values equal, each answer's probability is the single
:class:`~roial_torch.likelihoods.OrdinalLikelihood`'s (tested); the derivatives are the
closed forms of :func:`~roial_torch.likelihoods.links.cdf_interval_derivatives`, tested
against automatic differentiation.
"""

from __future__ import annotations

import math

import torch
from gpytorch.constraints import Positive
from gpytorch.module import Module
from torch import Tensor

from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.likelihoods._validation import check_ordinal_labels, hyperparameter_value
from roial_torch.likelihoods.links import as_link, cdf_interval_derivatives, log_cdf, log_cdf_interval
from roial_torch.population.priors import PopulationPrior

__all__ = ["ParticipantOrdinalLikelihood", "ParticipantPreferenceLikelihood"]

#: Default spread of a population (the initial :math:`\tau` of each population prior, on its
#: transformed scale: log for noises and gaps, the value itself for the first threshold).
DEFAULT_POPULATION_SCALE = 0.5


def _per_participant(value, num: int, shape: tuple[int, ...], name: str, dtype=None) -> Tensor:
    """``value`` (one for all or one per participant) as a ``num x shape`` float tensor of ``dtype``
    (numbers read at that precision, never rounded through the default dtype); without ``dtype``
    a tensor's own float dtype (numbers: the default dtype, integers float64)."""
    if not torch.is_tensor(value):
        value = torch.as_tensor(value, dtype=dtype)
    t = value.to(dtype) if dtype is not None else (value if value.is_floating_point() else value.double())
    if t.shape == torch.Size(shape):
        t = t.expand(num, *shape)
    if t.shape != torch.Size((num, *shape)):
        raise ValueError(f"{name} must have shape {shape} (all participants) or {(num, *shape)}, got {tuple(t.shape)}.")
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} must be finite, got {t.tolist()}.")
    return t.clone()


def _check_participants(participants: Tensor, like: Tensor, num: int) -> Tensor:
    p = torch.as_tensor(participants, device=like.device)
    if p.is_floating_point() or p.dtype == torch.bool:
        raise ValueError(f"participants must be integer indices, got dtype {p.dtype}.")
    p = p.long()
    if p.numel() and (int(p.min()) < 0 or int(p.max()) >= num):
        raise ValueError(f"participants must lie in 0..{num - 1}, got {sorted(set(p.reshape(-1).tolist()))}.")
    return p


class _ParticipantNoise(Module):
    """The ``noise`` of both participant likelihoods: ``P`` positive noises, one per participant,
    stored as ``raw_noise`` under a ``Positive`` constraint (the subclass registers both)."""

    @property
    def noise(self) -> Tensor:
        r"""``P`` noises, one per participant (:math:`c_{o,p}` or :math:`c_{p,p}`)."""
        return self.raw_noise_constraint.transform(self.raw_noise)

    @noise.setter
    def noise(self, value) -> None:
        value = torch.as_tensor(value, dtype=self.raw_noise.dtype).to(self.raw_noise).expand_as(self.raw_noise)
        if not bool((value > 0).all()):
            raise ValueError(f"noise must be positive, got {value.tolist()}.")
        self.initialize(raw_noise=self.raw_noise_constraint.inverse_transform(value))


class ParticipantOrdinalLikelihood(_ParticipantNoise):
    r"""Ordinal labels judged with the thresholds and noise of the participant who gave them.

    Parameterised as :class:`~roial_torch.likelihoods.OrdinalLikelihood` is, per participant: a
    first threshold :math:`b_{p,1}` (``raw_first_threshold``, ``P``), ``r - 2`` positive gaps
    (``raw_threshold_gaps``, ``P x (r - 2)``) and :math:`c_{o,p}` (``raw_noise``, ``P``). Each
    has a :class:`~roial_torch.population.PopulationPrior` (learnable location and spread): a
    log-normal population of noises and of each gap, a normal population of first thresholds
    whose mean is held (it fixes the location of the utility, as ``b_1`` does for one
    participant) and whose spread is learned.

    Args:
        num_participants: ``P``.
        thresholds: ``r - 1`` increasing thresholds for everyone, or ``P x (r - 1)``.
        noise: :math:`c_o > 0` for everyone, or ``P`` of them.
        link: ``"logit"``, ``"probit"`` or a :class:`~roial_torch.likelihoods.Link`.
        population_scale: Initial spread :math:`\tau` of each population prior.
        learn_first_threshold: Whether each participant's :math:`b_{p,1}` is learned (their
            location relative to the others; the population mean stays fixed).

    Example:
        >>> lik = ParticipantOrdinalLikelihood(3, thresholds=[-0.5, 0.0, 0.5], noise=0.1)
        >>> lik.log_likelihood(torch.tensor([0.2, 0.2]), torch.tensor([2, 2]), torch.tensor([0, 2]))
        >>> view = lik.bind(torch.tensor([0, 2]))   # for the solver: participants fixed
        >>> view.log_likelihood(torch.tensor([0.2, 0.2]), torch.tensor([2, 2]))
    """

    def __init__(
        self,
        num_participants: int,
        thresholds,
        noise,
        *,
        link="logit",
        population_scale: float = DEFAULT_POPULATION_SCALE,
        learn_first_threshold: bool = True,
    ) -> None:
        super().__init__()
        P = int(num_participants)
        if P < 1:
            raise ValueError(f"num_participants must be at least 1, got {num_participants!r}.")
        b = torch.as_tensor(thresholds)
        b = b if b.is_floating_point() else b.double()
        r1 = b.shape[-1] if b.dim() else 0
        if r1 < 1:
            raise ValueError(f"thresholds must have r - 1 >= 1 entries, got shape {tuple(b.shape)}.")
        b = _per_participant(b, P, (r1,), "thresholds")
        if r1 > 1 and not bool((b[:, 1:] > b[:, :-1]).all()):
            raise ValueError(f"thresholds must be strictly increasing for every participant, got {b.tolist()}.")
        c = _per_participant(noise, P, (), "noise", dtype=b.dtype)
        if not bool((c > 0).all()):
            raise ValueError(f"noise must be positive, got {c.tolist()}.")
        self.link = as_link(link)
        self.num_participants, self.num_categories = P, r1 + 1
        dtype = b.dtype
        self.register_parameter("raw_first_threshold", torch.nn.Parameter(b[:, 0].clone(),
                                                                          requires_grad=learn_first_threshold))
        self.register_parameter("raw_threshold_gaps", torch.nn.Parameter(torch.zeros(P, r1 - 1, dtype=dtype)))
        self.register_parameter("raw_noise", torch.nn.Parameter(torch.zeros(P, dtype=dtype)))
        self.register_constraint("raw_threshold_gaps", Positive())
        self.register_constraint("raw_noise", Positive())
        self.threshold_gaps = b[:, 1:] - b[:, :-1]
        self.noise = c
        tau = torch.tensor(population_scale, dtype=dtype)
        gaps0 = (b[:, 1:] - b[:, :-1]).mean(0)
        self.register_prior("noise_prior", PopulationPrior(c.log().mean(), tau), hyperparameter_value("noise"))
        if r1 > 1:
            self.register_prior("threshold_gaps_prior", PopulationPrior(gaps0.log(), tau.expand_as(gaps0)),
                                hyperparameter_value("threshold_gaps"))
        self.register_prior(
            "first_threshold_prior",
            PopulationPrior(b[:, 0].mean(), tau, transform="identity", learn_loc=False),
            hyperparameter_value("first_threshold"),
        )

    # ------------------------------------------------------------------ hyperparameters
    @property
    def first_threshold(self) -> Tensor:
        r"""``P`` first thresholds :math:`b_{p,1}`."""
        return self.raw_first_threshold

    @property
    def threshold_gaps(self) -> Tensor:
        """``P x (r - 2)`` positive gaps."""
        return self.raw_threshold_gaps_constraint.transform(self.raw_threshold_gaps)

    @threshold_gaps.setter
    def threshold_gaps(self, value) -> None:
        raw = self.raw_threshold_gaps
        value = torch.as_tensor(value, dtype=raw.dtype).to(raw).expand_as(raw)
        if not bool((value > 0).all()):
            raise ValueError(f"threshold_gaps must be positive, got {value.tolist()}.")
        self.initialize(raw_threshold_gaps=self.raw_threshold_gaps_constraint.inverse_transform(value))

    @property
    def thresholds(self) -> Tensor:
        """``P x (r - 1)`` thresholds, one row per participant."""
        b1 = self.raw_first_threshold.unsqueeze(-1)
        return torch.cat([b1, b1 + self.threshold_gaps.cumsum(-1)], dim=-1)

    @thresholds.setter
    def thresholds(self, value) -> None:
        b = _per_participant(value, self.num_participants, (self.num_categories - 1,), "thresholds",
                             dtype=self.raw_first_threshold.dtype).to(self.raw_first_threshold)
        with torch.no_grad():
            self.raw_first_threshold.copy_(b[:, 0])
        if b.shape[-1] > 1:
            self.threshold_gaps = b[:, 1:] - b[:, :-1]

    # ------------------------------------------------------------------ evaluation
    def check_labels(self, labels: Tensor) -> Tensor:
        """``labels`` as long after checking they are integers in ``0..r-1``."""
        return check_ordinal_labels(labels, self.num_categories)

    def _bounds(self, f: Tensor, labels: Tensor, participants: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        p = _check_participants(participants, f, self.num_participants)
        b = self.thresholds.to(f)
        zero = b.new_zeros(b.shape[0], 1)
        edges = torch.cat([zero, b, zero], dim=-1)  # P x (r + 1), outer edges placeholders
        c = self.noise.to(f)[p]
        r = self.num_categories
        up = labels + 1
        upper = (edges[p, up] - f) / c
        lower = (edges[p, up - 1] - f) / c
        # infinite outer edges set after the division (no inf / c_o in the graph)
        upper = torch.where(up == r, torch.full_like(upper, math.inf), upper)
        lower = torch.where(up == 1, torch.full_like(lower, -math.inf), lower)
        return upper, lower, c

    def log_likelihood(self, f: Tensor, labels: Tensor, participants: Tensor) -> Tensor:
        r""":math:`\log P(y_i \mid f_i, p_i)` elementwise (``f``, ``labels``, ``participants`` of one shape)."""
        upper, lower, _ = self._bounds(f, labels, participants)
        return log_cdf_interval(upper, lower, self.link)

    def derivatives(self, f: Tensor, labels: Tensor, participants: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        r"""``(log P, d/df log P, -d^2/df^2 log P)`` elementwise, closed form with each participant's
        :math:`c_{o,p}` (:func:`~roial_torch.likelihoods.links.cdf_interval_derivatives`)."""
        upper, lower, c = self._bounds(f, labels, participants)
        log_p, d, w = cdf_interval_derivatives(upper, lower, self.link)
        return log_p, d / c, w / (c * c)

    def bind(self, participants: Tensor) -> BoundOrdinalLikelihood:
        """The view with the participants of ``n_o`` labels fixed (what the solver calls)."""
        return BoundOrdinalLikelihood(self, participants)

    def participant(self, index: int) -> OrdinalLikelihood:
        """Participant ``index``'s values as a plain :class:`~roial_torch.likelihoods.OrdinalLikelihood`
        (default priors around them; a copy, not a view)."""
        return OrdinalLikelihood(self.thresholds[index].detach().clone(), self.noise[index].detach().clone(),
                                 link=self.link)

    def extra_repr(self) -> str:
        return f"num_participants={self.num_participants}, num_categories={self.num_categories}, link={self.link!r}"


class ParticipantPreferenceLikelihood(_ParticipantNoise):
    r"""Preferences judged with the noise :math:`c_{p,p}` of the participant who gave them.

    Args:
        num_participants: ``P``.
        noise: :math:`c_p > 0` for everyone, or ``P`` of them (``raw_noise``, ``P``), with a
            log-normal :class:`~roial_torch.population.PopulationPrior`.
        link: ``"logit"``, ``"probit"`` or a :class:`~roial_torch.likelihoods.Link`.
        population_scale: Initial spread :math:`\tau` of the population prior (log scale).

    Example:
        >>> lik = ParticipantPreferenceLikelihood(2, noise=[0.02, 0.05])
        >>> lik.log_likelihood(torch.tensor([0.03, 0.03]), torch.tensor([0, 1]))
    """

    def __init__(self, num_participants: int, noise, *, link="logit",
                 population_scale: float = DEFAULT_POPULATION_SCALE) -> None:
        super().__init__()
        P = int(num_participants)
        if P < 1:
            raise ValueError(f"num_participants must be at least 1, got {num_participants!r}.")
        c = _per_participant(noise, P, (), "noise")
        if not bool((c > 0).all()):
            raise ValueError(f"noise must be positive, got {c.tolist()}.")
        self.link = as_link(link)
        self.num_participants = P
        self.register_parameter("raw_noise", torch.nn.Parameter(torch.zeros(P, dtype=c.dtype)))
        self.register_constraint("raw_noise", Positive())
        self.noise = c
        tau = torch.tensor(population_scale, dtype=c.dtype)
        self.register_prior("noise_prior", PopulationPrior(c.log().mean(), tau), hyperparameter_value("noise"))

    def log_likelihood(self, difference: Tensor, participants: Tensor) -> Tensor:
        r""":math:`\log g(\Delta_i / c_{p,p_i})` elementwise for winner-minus-loser differences."""
        p = _check_participants(participants, difference, self.num_participants)
        return log_cdf(difference / self.noise.to(difference)[p], self.link)

    def derivatives(self, difference: Tensor, participants: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        r"""``(log P, d/dDelta log P, -d^2/dDelta^2 log P)`` elementwise, closed form."""
        p = _check_participants(participants, difference, self.num_participants)
        c = self.noise.to(difference)[p]
        z = difference / c
        log_p, d, w = cdf_interval_derivatives(z, torch.full_like(z, -math.inf), self.link)
        return log_p, -d / c, w / (c * c)

    def bind(self, participants: Tensor) -> BoundPreferenceLikelihood:
        """The view with the participants of ``m`` comparisons fixed (what the solver calls)."""
        return BoundPreferenceLikelihood(self, participants)

    def participant(self, index: int) -> PreferenceLikelihood:
        """Participant ``index``'s noise as a plain :class:`~roial_torch.likelihoods.PreferenceLikelihood` (a copy)."""
        return PreferenceLikelihood(self.noise[index].detach().clone(), link=self.link)

    def extra_repr(self) -> str:
        return f"num_participants={self.num_participants}, link={self.link!r}"


class _Bound(torch.nn.Module):
    """A per-participant likelihood with the participants of one feedback's answers fixed."""

    def __init__(self, likelihood: torch.nn.Module, participants: Tensor) -> None:
        super().__init__()
        self.likelihood = likelihood
        p = torch.as_tensor(participants)
        if p.dim() != 1:
            raise ValueError(f"participants must be 1-d (one per answer), got shape {tuple(p.shape)}.")
        self.register_buffer("participants", _check_participants(p, p, likelihood.num_participants), persistent=False)

    @property
    def link(self):
        return self.likelihood.link

    def _participants(self, x: Tensor) -> Tensor:
        if x.shape != self.participants.shape:
            raise ValueError(
                f"this likelihood is bound to {self.participants.numel()} answers (one feedback's, in order); got "
                f"utilities of shape {tuple(x.shape)}. Call the unbound likelihood with participants= instead."
            )
        return self.participants.to(x.device)


class BoundOrdinalLikelihood(_Bound):
    """:class:`ParticipantOrdinalLikelihood` with the participants of ``n_o`` labels fixed: an
    :class:`~roial_torch.likelihoods.OrdinalLikelihoodLike` for the solver and the evidence."""

    @property
    def num_categories(self) -> int:
        return self.likelihood.num_categories

    def check_labels(self, labels: Tensor) -> Tensor:
        return self.likelihood.check_labels(labels)

    def log_likelihood(self, f: Tensor, labels: Tensor) -> Tensor:
        return self.likelihood.log_likelihood(f, labels, self._participants(f))

    def derivatives(self, f: Tensor, labels: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        return self.likelihood.derivatives(f, labels, self._participants(f))


class BoundPreferenceLikelihood(_Bound):
    """:class:`ParticipantPreferenceLikelihood` with the participants of ``m`` comparisons fixed:
    a :class:`~roial_torch.likelihoods.PreferenceLikelihoodLike` for the solver and the evidence."""

    def log_likelihood(self, difference: Tensor) -> Tensor:
        return self.likelihood.log_likelihood(difference, self._participants(difference))

    def derivatives(self, difference: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        return self.likelihood.derivatives(difference, self._participants(difference))
