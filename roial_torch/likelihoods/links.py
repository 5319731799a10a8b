r"""Link functions ``g`` and their log-space helpers.

A link maps a standardised utility difference ``z`` to a probability ``g(z)``: it is the
CDF of a continuous distribution on the real line. Two links are built in, both symmetric
(``g(-z) = 1 - g(z)``), with closed-form derivatives and Gaussian expectations:

- ``"logit"``: the logistic sigmoid :math:`g(z) = 1 / (1 + e^{-z})` (the paper's choice);
- ``"probit"``: the standard normal CDF :math:`g(z) = \Phi(z)`.

Any other link is a :class:`Link` object (subclass it and implement :meth:`Link.log_cdf`;
everything else has a generic default). Every function below takes ``link`` as one of the
two names or a :class:`Link`; the names take the closed-form fast paths.

Every quantity the likelihoods need is computed here in log space so that it is finite
for any finite argument (``|z|`` up to ``1e6`` and beyond):

- :func:`log_cdf`: :math:`\log g(z)`;
- :func:`log_cdf_interval`: :math:`\log(g(a) - g(c))` for ``c < a`` with either bound
  allowed to be infinite (the outer ordinal categories);
- :func:`cdf_interval_derivatives`: the first and negated second derivative of
  :math:`\log(g(a - t) - g(c - t))` with respect to ``t`` at ``t = 0``, in closed form
  for the Newton solver (by automatic differentiation for a :class:`Link` that does not
  override :meth:`Link.interval_derivatives`).

The logistic sigmoid is also available as a mixture of probits,
:math:`\sigma(z) \approx \sum_i w_i \Phi(s_i z)` (:data:`PROBIT_MIXTURE_WEIGHTS`,
:data:`PROBIT_MIXTURE_SCALES`, maximum absolute error 5e-6), which makes Gaussian
expectations of the link closed form (:func:`expected_cdf`).

The acquisition numerics (:mod:`roial_torch.acquisition.information`) know only the two
built-in links and refuse a :class:`Link` through :data:`validate_link`.
"""

from __future__ import annotations


import math
from collections.abc import Callable

import torch
from botorch.utils.probability.utils import log_ndtr, log_phi, log_prob_normal_in, ndtr
from botorch.utils.safe_math import log1mexp
from torch import Tensor

from roial_torch.vocabulary import LINKS, LinkName, check_link


#: Weights of the 4-component probit mixture approximating the logistic sigmoid.
PROBIT_MIXTURE_WEIGHTS = (0.05987821, 0.36983917, 0.460526, 0.10975661)
#: Scales of the 4-component probit mixture approximating the logistic sigmoid.
PROBIT_MIXTURE_SCALES = (0.32048106, 0.47352832, 0.69579707, 1.01909603)


def logsigmoid(z: Tensor) -> Tensor:
    r""":math:`\log\sigma(z) = \min(z, 0) - \log(1 + e^{-|z|})`, exact in both tails.

    (``torch.nn.functional.logsigmoid`` computes the same but can be far slower on small
    CPU tensors: about 500x in a timing on a CPU build of torch; it depends on the build.)
    """
    return torch.clamp_max(z, 0.0) - torch.log1p(torch.exp(-z.abs()))


#: The built-in links' validation is the vocabulary's (one rule everywhere). It refuses a
#: :class:`Link`: code that knows only the built-in links (the information gain) uses it.
validate_link = check_link


class Link:
    r"""A link function :math:`g`, the CDF of a continuous distribution, in log space.

    The likelihoods take a ``Link`` wherever they take ``"logit"`` or ``"probit"``
    (``OrdinalLikelihood(..., link=MyLink())``, ``PreferenceLikelihood(..., link=MyLink())``),
    and the model, its Newton solver and the evidence then use it throughout. Only
    :meth:`log_cdf` is required; the other methods have generic defaults that a subclass
    may override with closed forms (faster, or more accurate where the default cancels):

    ===============================  ==========================================  ======================
    method                           computes (elementwise)                      default
    ===============================  ==========================================  ======================
    ``log_cdf(z)`` (required)        :math:`\log g(z)`                           --
    ``cdf(z)``                       :math:`g(z)`                                :math:`e^{\log g}`
    ``log_sf(z)``                    :math:`\log(1 - g(z))`                      ``log1mexp(log g)``
    ``log_cdf_interval(a, c)``       :math:`\log(g(a) - g(c))`, ``c < a``        log-space identity
    ``interval_derivatives(a, c)``   :math:`(\ell, \ell'(0), -\ell''(0))`,        autograd of the above
                                     :math:`\ell(t) = \log(g(a-t) - g(c-t))`
    ``expected_cdf(m, v)``           :math:`E[g(Z)]`, :math:`Z \sim N(m, v)`      trapezoid rule
    ===============================  ==========================================  ======================

    Contract: every method takes and returns tensors of one broadcast shape and of the
    input's dtype; ``a`` may be ``+inf`` and ``c`` ``-inf`` (the outer ordinal
    categories). ``log_cdf`` must be accurate to *relative* precision in both tails: for
    :math:`z \to -\infty` (``log g`` large and negative) and for :math:`z \to +\infty`,
    where :math:`\log g(z) \approx -(1 - g(z))` must not round to 0 (compute it as
    ``log1p(-survival(z))`` there). Then the default interval probabilities are accurate in
    both tails too, and so are their derivatives once ``log_sf`` is given as well (see
    :meth:`log_sf` for the default's error in the upper tail).

    The solver's guarantees (a unique MAP, Newton steps with :math:`H \succeq I`) need a
    log-concave :math:`g` (a log-concave density suffices: logistic, normal, Gumbel).
    Heavy-tailed links (Cauchy, Student-t) are not log-concave far in their tails; the
    solver then damps the negative curvature (a modified Newton step) and converges to a
    local MAP, where the Laplace approximation uses the exact curvature.

    Symmetric links (:math:`g(-z) = 1 - g(z)`) make preferences consistent
    (:math:`P(a \succ b) + P(b \succ a) = 1`); an asymmetric link is accepted and used as
    written, :math:`P(x_w \succ x_l) = g((f_w - f_l)/c_p)`.

    Example:
        >>> class CauchyLink(Link):
        ...     def log_cdf(self, z):  # g(z) = 1/2 + atan(z)/pi, in log space in both tails
        ...         lower = torch.log(torch.atan2(torch.ones_like(z), -z) / math.pi)
        ...         upper = torch.log1p(-torch.atan2(torch.ones_like(z), z) / math.pi)
        ...         return torch.where(z < 0, lower, upper)
        >>> lik = OrdinalLikelihood([-0.5, 0.0, 0.5], 0.1, link=CauchyLink())
    """

    #: Name shown in messages (default: the class name).
    name: str | None = None

    def log_cdf(self, z: Tensor) -> Tensor:
        r""":math:`\log g(z)` for ``z`` of any shape (finite ``z``)."""
        raise NotImplementedError(f"{type(self).__name__} must implement log_cdf(z).")

    def cdf(self, z: Tensor) -> Tensor:
        r""":math:`g(z)`."""
        return torch.exp(self.log_cdf(z))

    def log_sf(self, z: Tensor) -> Tensor:
        r""":math:`\log(1 - g(z))`, the log survival function.

        Default: :math:`\log(1 - e^{\log g(z)})` (BoTorch's ``log1mexp``): accurate in
        value wherever ``log_cdf`` is, but its second derivative (the curvature of intervals
        in the upper tail) carries an absolute error of about
        :math:`\epsilon / (1 - g(z))` and overflows where :math:`1 - g(z) < 10^{-150}`.
        Override it (e.g. ``log_cdf(-z)`` for a symmetric link) for full accuracy there.
        """
        return log1mexp(self.log_cdf(z))

    def log_cdf_interval(self, upper: Tensor, lower: Tensor) -> Tensor:
        r""":math:`\log(g(a) - g(c))` for ``c < a``, ``a = +inf`` and ``c = -inf`` allowed.

        Default, with :math:`\log g(+\infty) = 0` and :math:`\log g(-\infty) = -\infty`:
        :math:`\log g(a) + \log(1 - e^{\log g(c) - \log g(a)})`, and for intervals in the
        upper half (:math:`g(c) > 1/2`) the same on the survival function,
        :math:`\log S(c) + \log(1 - e^{\log S(a) - \log S(c)})`, so that neither tail
        loses digits. Finite, with finite derivatives, wherever ``c < a``.
        """
        upper, lower = torch.broadcast_tensors(upper, lower)
        has_upper, has_lower = torch.isfinite(upper), torch.isfinite(lower)
        a, c = _safe(upper, has_upper), _safe(lower, has_lower)
        with torch.no_grad():
            up = has_lower & (self.log_cdf(c) > -math.log(2.0))
        lo = ~up
        # each form on its own entries, benign zeros elsewhere ("double where": no NaN
        # gradient from the entries a form does not serve)
        zero = torch.zeros_like(a)
        a_lo, c_lo, a_up, c_up = (torch.where(m, x, zero) for m, x in ((lo, a), (lo, c), (up, a), (up, c)))
        log_ga = torch.where(has_upper & lo, self.log_cdf(a_lo), zero)
        log_gc = torch.where(has_lower & lo, self.log_cdf(c_lo), torch.full_like(c, -math.inf))
        log_sc = torch.where(up, self.log_sf(c_up), zero)
        log_sa = torch.where(has_upper & up, self.log_sf(a_up), torch.full_like(a, -math.inf))
        return torch.where(up, log_sc + log1mexp(log_sa - log_sc), log_ga + log1mexp(log_gc - log_ga))

    def interval_derivatives(self, upper: Tensor, lower: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        r"""``(l(0), l'(0), -l''(0))`` of :math:`\ell(t) = \log(g(a - t) - g(c - t))`.

        Default: two reverse-mode passes through :meth:`log_cdf_interval`
        (:func:`elementwise_derivatives`); differentiable in ``upper`` and ``lower`` when
        autograd is on.
        """
        upper, lower = torch.broadcast_tensors(upper, lower)
        return elementwise_derivatives(lambda t: self.log_cdf_interval(upper - t, lower - t), torch.zeros_like(upper))

    def expected_cdf(self, z_mean: Tensor, z_var: Tensor) -> Tensor:
        r""":math:`E[g(Z)]` for :math:`Z \sim N(\mu, v)` (``mu = +-inf`` gives 1 or 0).

        Default: the trapezoid rule in :math:`\epsilon` over :math:`Z = \mu + \sqrt v\,\epsilon`,
        :math:`|\epsilon| \le 8.5`, with spacing :math:`\min(1, 1/\sqrt v)/4`, so that it
        resolves both the Gaussian and the link (unit width). For a link analytic in the
        strip :math:`|\mathrm{Im}\, z| < 1` (logistic, normal, Cauchy, Student-t) the error
        is below 1e-9 while :math:`\sqrt v \le 60` (up to 4,081 nodes); beyond, the node
        count is capped and the spacing exceeds the link's width.
        """
        z_mean, z_var = torch.broadcast_tensors(z_mean, z_var)
        finite = torch.isfinite(z_mean)
        m = _safe(z_mean, finite)
        sd = z_var.clamp_min(0.0).sqrt()
        sd_max = sd[finite].max().item() if finite.any() else 0.0
        spacing = min(1.0, 1.0 / sd_max if sd_max > 0 else 1.0) / 4
        nodes = min(2 * math.ceil(8.5 / spacing) + 1, _MAX_EXPECTATION_NODES)
        eps = torch.linspace(-8.5, 8.5, nodes, dtype=m.dtype, device=m.device)
        weights = torch.exp(-0.5 * eps * eps)
        weights = weights / weights.sum()
        flat_m, flat_sd = m.reshape(-1, 1), sd.reshape(-1, 1)
        step = max(1, (1 << 22) // nodes)  # bound the memory of one block
        parts = [
            (self.cdf(flat_m[i : i + step] + flat_sd[i : i + step] * eps) * weights).sum(-1)
            for i in range(0, flat_m.shape[0], step)
        ]
        out = torch.cat(parts).reshape(m.shape) if parts else m.clone()
        return torch.where(finite, out, (z_mean > 0).to(m.dtype))

    def __repr__(self) -> str:
        return self.name or f"{type(self).__name__}()"


_MAX_EXPECTATION_NODES = 4081


def as_link(link: LinkName | Link) -> LinkName | Link:
    """``link`` if it is a built-in link's name (checked by the vocabulary) or a :class:`Link`.

    Raises:
        ValueError: naming the built-in links, for any other value.
    """
    if isinstance(link, Link):
        return link
    if isinstance(link, str):
        return check_link(link)
    raise ValueError(f"link must be one of {LINKS} or a roial_torch.likelihoods.Link, got {link!r}.")


def elementwise_derivatives(fn: Callable[[Tensor], Tensor], x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    r"""``(fn(x), fn'(x), -fn''(x))`` of an *elementwise* function, by automatic differentiation.

    ``fn(x)[i]`` must depend on ``x[i]`` alone (and on fixed parameters), so the gradient
    of ``fn(x).sum()`` is the vector of derivatives: two reverse-mode passes give both
    derivatives for every element at once. This is the fallback for likelihoods and links
    that do not provide closed forms.

    With autograd enabled the results stay differentiable (in ``x`` and in whatever
    ``fn`` depends on, e.g. hyperparameters), as the evidence needs; under
    ``torch.no_grad()`` (the Newton solver) they are plain tensors.

    Args:
        fn: Elementwise function, ``... -> ...``.
        x: Points, any shape.

    Returns:
        Three tensors of ``x``'s shape.
    """
    keep_graph = torch.is_grad_enabled()
    with torch.enable_grad():
        t = x if keep_graph and x.requires_grad else x.detach().requires_grad_(True)
        value = fn(t)
        (d,) = torch.autograd.grad(value.sum(), t, create_graph=True, allow_unused=True)
        d = torch.zeros_like(value) if d is None else d
        dd = None
        if d.requires_grad:
            (dd,) = torch.autograd.grad(d.sum(), t, create_graph=keep_graph, allow_unused=True)
        dd = torch.zeros_like(value) if dd is None else dd
    if not keep_graph:
        value, d, dd = value.detach(), d.detach(), dd.detach()
    return value, d, -dd


def cdf(z: Tensor, link: LinkName | Link) -> Tensor:
    r"""The link :math:`g(z)`."""
    if isinstance(link, Link):
        return link.cdf(z)
    return torch.sigmoid(z) if link == "logit" else ndtr(z)


def log_cdf(z: Tensor, link: LinkName | Link) -> Tensor:
    r"""Log of the link, :math:`\log g(z)`, accurate in both tails."""
    if isinstance(link, Link):
        return link.log_cdf(z)
    return logsigmoid(z) if link == "logit" else log_ndtr(z)


def _safe(x: Tensor, keep: Tensor) -> Tensor:
    # Replace masked-out (infinite) entries by 0 so that neither the value nor the
    # gradient of the branch that is not taken can produce NaN ("double where").
    return torch.where(keep, x, torch.zeros_like(x))


def log_cdf_interval(upper: Tensor, lower: Tensor, link: LinkName | Link) -> Tensor:
    r"""Log-probability of an interval, :math:`\log(g(a) - g(c))` for ``c < a``.

    ``upper`` (``a``) may be ``+inf`` and ``lower`` (``c``) may be ``-inf``; the result and
    its gradient are finite wherever ``c < a`` and at least one bound is finite.

    For the logistic link the identity
    :math:`\sigma(a) - \sigma(c) = \sigma(a)\,\sigma(-c)\,(1 - e^{c - a})` gives
    :math:`\log\sigma(a) + \log\sigma(-c) + \log(1 - e^{c-a})`, with no cancellation.
    For the probit link BoTorch's ``log_prob_normal_in`` is used for two finite bounds.

    Args:
        upper: Upper bounds ``a``, any shape.
        lower: Lower bounds ``c``, broadcastable with ``upper``.
        link: ``"logit"``, ``"probit"`` or a :class:`Link`.

    Returns:
        The log-probabilities, of the broadcast shape.
    """
    if isinstance(link, Link):
        return link.log_cdf_interval(upper, lower)
    upper, lower = torch.broadcast_tensors(upper, lower)
    has_upper = torch.isfinite(upper)
    has_lower = torch.isfinite(lower)
    a = _safe(upper, has_upper)
    c = _safe(lower, has_lower)
    if link == "logit":
        both = has_upper & has_lower
        gap = _safe(c - a, both) - (~both).to(a.dtype)  # any negative value where unused
        return (
            torch.where(has_upper, logsigmoid(a), torch.zeros_like(a))
            + torch.where(has_lower, logsigmoid(-c), torch.zeros_like(c))
            + torch.where(both, log1mexp(gap), torch.zeros_like(gap))
        )
    # probit
    only_upper = has_upper & ~has_lower
    only_lower = has_lower & ~has_upper
    both = has_upper & has_lower
    out = torch.zeros_like(a)
    out = torch.where(only_upper, log_ndtr(a), out)
    out = torch.where(only_lower, log_ndtr(-c), out)
    if both.any():
        # log_prob_normal_in requires lower < upper everywhere; feed a dummy interval
        # where the entry is not a two-sided one.
        lo = torch.where(both, c, torch.full_like(c, -1.0))
        hi = torch.where(both, a, torch.full_like(a, 1.0))
        out = torch.where(both, log_prob_normal_in(lo, hi), out)
    return out


def cdf_interval_derivatives(
    upper: Tensor, lower: Tensor, link: LinkName | Link
) -> tuple[Tensor, Tensor, Tensor]:
    r"""Log-probability of an interval and its derivatives under a common shift.

    With :math:`\ell(t) = \log(g(a - t) - g(c - t))` this returns
    :math:`\ell(0)`, :math:`d = \ell'(0)` and :math:`w = -\ell''(0) \ge 0`.

    Logistic link, :math:`s_a = \sigma(a)`, :math:`s_c = \sigma(c)` (exact, no division
    by a difference of probabilities):

    .. math::
        d = s_a + s_c - 1, \qquad w = s_a (1 - s_a) + s_c (1 - s_c).

    Probit link, :math:`Z = \Phi(a) - \Phi(c)`, ratios evaluated in log space:

    .. math::
        d = \frac{\phi(c) - \phi(a)}{Z}, \qquad
        w = \frac{a\phi(a) - c\phi(c)}{Z} + d^2 ,

    which equals one minus the variance of a standard normal truncated to
    :math:`[c, a]`, hence lies in ``[0, 1]``. Far in a tail, where this difference cancels,
    an asymptotic series is used (:func:`_probit_curvature`); the result is clamped to
    ``[0, 1]`` against rounding (exact bounds, not tuning constants).

    Args:
        upper: Upper bounds ``a`` (``+inf`` allowed).
        lower: Lower bounds ``c`` (``-inf`` allowed), broadcastable with ``upper``.
        link: ``"logit"``, ``"probit"`` or a :class:`Link` (its
            :meth:`Link.interval_derivatives`).

    Returns:
        ``(log_prob, d, w)``, each of the broadcast shape.
    """
    if isinstance(link, Link):
        return link.interval_derivatives(upper, lower)
    upper, lower = torch.broadcast_tensors(upper, lower)
    log_p = log_cdf_interval(upper, lower, link)
    has_upper = torch.isfinite(upper)
    has_lower = torch.isfinite(lower)
    if link == "logit":
        s_a = torch.where(has_upper, torch.sigmoid(_safe(upper, has_upper)), torch.ones_like(upper))
        s_c = torch.where(has_lower, torch.sigmoid(_safe(lower, has_lower)), torch.zeros_like(lower))
        return log_p, s_a + s_c - 1, s_a * (1 - s_a) + s_c * (1 - s_c)
    a = _safe(upper, has_upper)
    c = _safe(lower, has_lower)
    zero = torch.zeros_like(a)
    r_a = torch.where(has_upper, torch.exp(log_phi(a) - log_p), zero)  # phi(a) / Z
    r_c = torch.where(has_lower, torch.exp(log_phi(c) - log_p), zero)  # phi(c) / Z
    d = r_c - r_a
    return log_p, d, _probit_curvature(a, c, has_upper, has_lower, r_a, r_c, d)


# Beyond this distance into a tail, a r_a + d^2 cancels catastrophically (relative error
# about a^2 * eps) while the asymptotic series below is accurate to about 1e4 / a^12.
_TAIL = 40.0


def _probit_curvature(a, c, has_upper, has_lower, r_a, r_c, d) -> Tensor:
    r"""``w = 1 - Var[N(0,1) truncated to [c, a]]`` without cancellation in the tails.

    Directly, ``w = a r_a - c r_c + d^2``. When the interval lies far in one tail and the
    far bound's density is negligible, the truncated normal is the one-sided one at the
    near bound ``u`` (reflected to ``u < 0``), whose curvature is
    :math:`\lambda(u)(u + \lambda(u))` with the inverse Mills ratio :math:`\lambda`; from
    the asymptotic series :math:`\Phi(u) = \phi(u)/|u| \cdot S`,
    :math:`S = \sum_k (-1)^k (2k-1)!!\, u^{-2k}`, it equals :math:`-u^2 (S - 1) / S^2`.
    """
    w = a * r_a - c * r_c + d * d
    # Near bound u (< 0 after reflection) and the log-density ratio of far to near bound.
    upper_side = has_upper & (~has_lower | (a + c <= 0))
    u = torch.where(upper_side, a, -c)
    far = torch.where(upper_side, c, -a)
    has_far = has_upper & has_lower
    log_ratio = torch.where(has_far, log_phi(_safe(far, has_far)) - log_phi(u), torch.full_like(u, -torch.inf))
    tail = (u < -_TAIL) & (log_ratio < -50.0)
    if tail.any():
        inv = 1.0 / torch.where(tail, u, torch.full_like(u, -_TAIL)) ** 2
        s_minus_1 = torch.zeros_like(inv)
        term = torch.ones_like(inv)
        for k in range(1, 7):
            term = -term * (2 * k - 1) * inv
            s_minus_1 = s_minus_1 + term
        asym = -s_minus_1 / inv / (1 + s_minus_1) ** 2
        w = torch.where(tail, asym, w)
    return w.clamp(0.0, 1.0)


def expected_cdf(z_mean: Tensor, z_var: Tensor, link: LinkName | Link) -> Tensor:
    r"""Gaussian expectation of the link, :math:`E[g(Z)]` for :math:`Z \sim N(\mu, v)`.

    Probit: exactly :math:`\Phi(\mu / \sqrt{1 + v})`. Logit: through the probit mixture,
    :math:`\sum_i w_i \Phi(s_i \mu / \sqrt{1 + s_i^2 v})` (error below 5e-6).

    Args:
        z_mean: Means ``mu``, any shape.
        z_var: Variances ``v >= 0``, broadcastable with ``z_mean``.
        link: ``"logit"``, ``"probit"`` or a :class:`Link` (its :meth:`Link.expected_cdf`).

    Returns:
        The expectations, of the broadcast shape.
    """
    if isinstance(link, Link):
        return link.expected_cdf(z_mean, z_var)
    if link == "probit":
        return ndtr(z_mean / torch.sqrt(1 + z_var))
    w, s = mixture_tensors(z_mean)
    z_mean, z_var = z_mean.unsqueeze(-1), z_var.unsqueeze(-1)
    return (w * ndtr(s * z_mean / torch.sqrt(1 + s * s * z_var))).sum(-1)


def mixture_tensors(like: Tensor) -> tuple[Tensor, Tensor]:
    """The probit-mixture weights and scales as tensors with ``like``'s dtype and device."""
    kw = {"dtype": like.dtype, "device": like.device}
    return torch.tensor(PROBIT_MIXTURE_WEIGHTS, **kw), torch.tensor(PROBIT_MIXTURE_SCALES, **kw)


