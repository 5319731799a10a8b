"""Lengthscale priors and policies on a grid of simulated users whose lengthscale is known (research).

Each unit is one (condition, function): the loop runs with fixed hyperparameters, and every policy
with fixed queries is evaluated on its trials (as ``benchmarks/learning_policies.py`` does); policies
with learned queries run loops of their own. Results are appended to a JSON-lines file as units
finish, so the script resumes.

Conditions: the users are paper-3d's (GP-prior functions, lengthscale 0.15, c~_o 0.1, c~_p 0.02),
the loop ``DEFAULT`` (ROI-variance, lambda -0.45, M 500, nugget 1e-4) with its lengthscale set as
the condition says:

- ``ls-right`` 0.15, ``ls-half`` 0.075, ``ls-twice`` 0.3, ``ls-default`` 0.2 (``DEFAULT``'s own guess);
- ``irrelevant``: users with lengthscales (0.15, 0.15, 5) (the third parameter hardly matters), model 0.15;
- ``lambda+0.45``: model 0.2, lambda +0.45 with ``"roial"``;
- ``noisier`` / ``less-noisy`` / ``noiseless``: model 0.2, users' c~_o, c~_p x3, /3, 0 (c~_p 0.02).

Priors on the lengthscales (``prior`` of a policy): ``old`` (the model's ``LogNormal(log 0.2, 0.75)``
whatever the preset), ``ln75`` (``LogNormal(log l0, 0.75)``, centred on the preset's ``l0``), ``ln100``
(sd 1.0), ``hc`` (a half-Cauchy on the lengthscale with scale ``l0``: the same as a half-Cauchy on the
inverse lengthscale with scale ``1 / l0``, SAAS-like; in log space a sech density centred on ``log l0``).

Run: ``python benchmarks/learning_lengthscales.py --conditions ls-half,ls-twice --first 60 --functions 8``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

CONDITIONS = ("ls-right", "ls-default", "ls-half", "ls-twice", "irrelevant", "lambda+0.45", "noisier",
              "less-noisy", "noiseless")
NOISES = ("ordinal_noise", "threshold_gaps", "preference_noise")
ALL = (*NOISES, "lengthscales")

#: name -> policy spec. ``queries`` "learned" gets a loop of its own.
POLICIES = {
    "fixed": {"mode": "fixed"},
    "map": {"mode": "map"},
    "posterior": {"mode": "posterior"},
    # the library's model average (HyperparameterPolicy.fixed_or_learned): lengthscales kept or learned
    "posterior-ls-avg": {"mode": "posterior", "learn": ALL, "prior": "saas", "fixed_or_learned": ["lengthscales"]},
    # the same mixture choosing the actions too (queries="learned" on the batched mixture)
    "postq-ls-avg": {"mode": "posterior", "learn": ALL, "prior": "saas", "fixed_or_learned": ["lengthscales"],
                     "queries": "learned"},
    # the model average with M2's MAP search started from the best of several lengthscale starts
    "posterior-ls-avg-ms": {"mode": "posterior", "learn": ALL, "prior": "saas", "fixed_or_learned": ["lengthscales"],
                            "multistart": (0.5, 2.0)},
    "posterior-ls-avg-ms4": {"mode": "posterior", "learn": ALL, "prior": "saas", "fixed_or_learned": ["lengthscales"],
                             "multistart": (0.5, 2.0, 4.0)},
    # the same model average under a half-Cauchy on the inverse lengthscale (log-space tails of rate 1)
    "posterior-ls-avg-hc": {"mode": "posterior", "learn": ALL, "prior": "hc", "fixed_or_learned": ["lengthscales"]},
}
POLICIES["posterior-ls-avg-bp"] = {**POLICIES["posterior-ls-avg-hc"], "prior": "bp"}
# the two models weighted by their leave-one-out label predictive instead of their evidence (pseudo-BMA);
# "-half": the log predictive halved (a softer choice)
POLICIES["posterior-ls-avg-loo"] = {**POLICIES["posterior-ls-avg"], "loo": 1.0}
POLICIES["posterior-ls-avg-loo-half"] = {**POLICIES["posterior-ls-avg"], "loo": 0.5}
# the two models weighted with EP's evidence at their modes instead of Laplace's (benchmarks/ep_evidence.py)
POLICIES["posterior-ls-avg-ep"] = {**POLICIES["posterior-ls-avg"], "ep": True}
for _pi in (20, 25, 32, 40):
    # the same with the guess's prior probability lowered (P(M1) = 0.20 .. 0.40)
    POLICIES[f"posterior-ls-avg-bp{_pi}"] = {**POLICIES["posterior-ls-avg-bp"], "prior_probability": _pi / 100}
    POLICIES[f"posterior-ls-avg-hc{_pi}"] = {**POLICIES["posterior-ls-avg-hc"], "prior_probability": _pi / 100}
    POLICIES[f"posterior-ls-avg-saas{_pi}"] = {**POLICIES["posterior-ls-avg"], "prior_probability": _pi / 100}
# three models: the guess kept (M1), the guess up to one common scale (Ms), all learned (M2); the prior
# probabilities (M1, Ms, M2) of each variant (scaled_average_draws, combine_average). On the development
# functions 60-67 (8 each) every variant beat posterior-ls-avg at ls-half (-0.017 to -0.028 ROI label error)
# and ls-twice (-0.007 to -0.012) at no cost at ls-right (<= +0.001), but lost at ls-default (+0.092 with the
# "scale" prior, +0.024 with the "line" one): there Ms won with a common lengthscale shorter than the truth.
# (prior probabilities, the prior of s): "scale" InverseSquaredHalfCauchy(1) on exp(s) in place of the
# lengthscales' priors; "line" M2's prior conditioned on the line (the product of the d coordinates' prior
# terms at log guess + s, normalised in s: for d = 3 centred on the guess (4/pi) sech(2s)^3, tails of rate 6)
AVERAGE3 = {"posterior-ls-avg3": ((1 / 3, 1 / 3, 1 / 3), "scale"), "posterior-ls-avg3h": ((0.5, 0.25, 0.25), "scale"),
            "posterior-ls-avg3s": ((0.25, 0.5, 0.25), "scale"),
            "posterior-ls-avg3c": ((1 / 3, 1 / 3, 1 / 3), "line"), "posterior-ls-avg3ch": ((0.5, 0.25, 0.25), "line")}
for _name, (_odds, _kind) in AVERAGE3.items():
    POLICIES[_name] = {"mode": "posterior", "learn": ALL, "prior": "saas", "average3": _odds, "scale_prior": _kind}
for _prior in ("old", "ln75", "ln100", "hc", "saas"):
    POLICIES[f"map-ls-{_prior}"] = {"mode": "map", "learn": ALL, "prior": _prior}
    POLICIES[f"posterior-ls-{_prior}"] = {"mode": "posterior", "learn": ALL, "prior": _prior}
    POLICIES[f"posterior-ls-{_prior}-is"] = {"mode": "posterior", "learn": ALL, "prior": _prior, "method": "importance"}
    POLICIES[f"mapq-ls-{_prior}"] = {"mode": "map", "learn": ALL, "prior": _prior, "queries": "learned"}
    POLICIES[f"posterior-ls-{_prior}-bma"] = {"mode": "posterior", "learn": ALL, "prior": _prior, "bma": True}
    POLICIES[f"mapq-ls-{_prior}-from20"] = {"mode": "map", "learn": ALL, "prior": _prior, "queries": "learned",
                                            "start_after": 20}


def model_lengthscale(condition: str):
    return {"ls-right": 0.15, "ls-half": 0.075, "ls-twice": 0.3, "irrelevant": 0.15}.get(condition, 0.2)


def _benchmark(condition: str):
    from roial_torch.simulation.benchmarks import Benchmark, _gp_prior, get_benchmark

    base = get_benchmark("paper-3d")
    if condition != "irrelevant":
        return base
    name = "lengthscales-irrelevant"
    return Benchmark(name, base.space, _gp_prior(name, 3, (0.15, 0.15, 5.0)), base.preset)


def _user_noise(condition: str) -> tuple[float, float]:
    return {"noisier": (0.3, 0.06), "less-noisy": (0.03, 0.006), "noiseless": (0.0, 0.02)}.get(condition, (0.1, 0.02))


def make_prior(kind: str, l0):
    import torch
    from gpytorch.priors import HalfCauchyPrior, LogNormalPrior

    l0 = torch.as_tensor(l0, dtype=torch.float64).reshape(1, -1)
    if kind == "ln75":
        return LogNormalPrior(l0.log(), torch.full_like(l0, 0.75))
    if kind == "ln100":
        return LogNormalPrior(l0.log(), torch.full_like(l0, 1.0))
    if kind == "hc":
        return HalfCauchyPrior(l0)
    if kind == "saas":
        return InverseSquaredHalfCauchyPrior(l0)
    if kind == "bp":
        return BetaPrimeLengthscalePrior(l0)
    raise ValueError(kind)


def _bp_class():
    import torch
    from gpytorch.priors import Prior
    from torch.distributions import constraints

    class _BetaPrime(Prior):
        """``l / a ~ BetaPrime(2, 1)``, ``p(l) = 2 a l / (l + a)^3``, ``a = l0 (sqrt 2 - 1)`` (median ``l0``): in log
        space tails of rate 2 towards short lengthscales (as the SAAS-like prior) and of rate 1 towards long ones
        (as a half-Cauchy)."""

        arg_constraints = {"lengthscale": constraints.positive}
        support = constraints.positive

        def __init__(self, lengthscale, validate_args=False, transform=None):
            torch.nn.Module.__init__(self)
            lengthscale = torch.as_tensor(lengthscale)
            torch.distributions.Distribution.__init__(self, lengthscale.shape, validate_args=validate_args)
            self.register_buffer("lengthscale", lengthscale.clone())
            self._transform = transform

        def expand(self, batch_shape):
            return _BetaPrime(self.lengthscale.expand(torch.Size(batch_shape)))

        def log_prob(self, value):
            log_a = torch.log(self.lengthscale) + math.log(math.sqrt(2) - 1)
            log_l = torch.log(value)
            return math.log(2) + log_a + log_l - 3 * torch.logaddexp(log_l, log_a)

    return _BetaPrime


def BetaPrimeLengthscalePrior(l0):  # noqa: N802
    global _BP
    if "_BP" not in globals():
        _BP = _bp_class()
    return _BP(l0)


def _saas_class():
    import torch
    from gpytorch.priors import Prior
    from torch.distributions import HalfCauchy, PowerTransform, TransformedDistribution

    class InverseSquaredHalfCauchyPrior(Prior, TransformedDistribution):
        """``1 / l^2 ~ HalfCauchy(1 / l0^2)`` as a density on ``l`` (median ``l0``, 90% in 0.28-3.6 ``l0``)."""

        def __init__(self, lengthscale, validate_args=False, transform=None):
            torch.nn.Module.__init__(self)
            lengthscale = torch.as_tensor(lengthscale)
            TransformedDistribution.__init__(
                self, HalfCauchy(lengthscale**-2), [PowerTransform(torch.tensor(-0.5, dtype=lengthscale.dtype))],
                validate_args=validate_args)
            self._transform = transform

        def expand(self, batch_shape):
            return InverseSquaredHalfCauchyPrior(self.base_dist.scale.expand(batch_shape) ** -0.5)

    return InverseSquaredHalfCauchyPrior


def InverseSquaredHalfCauchyPrior(l0):  # noqa: N802 (a class made on first use, picklable by name)
    global _SAAS
    if "_SAAS" not in globals():
        _SAAS = _saas_class()
    return _SAAS(l0)


def set_lengthscale_prior(kernel, kind: str | None) -> None:
    """Replace the lengthscale prior of ``kernel``'s base kernel (``old``/``None``: keep it)."""
    if kind in (None, "old"):
        return
    base = kernel.base_kernel
    l0 = base.lengthscale.detach().clone()
    base.register_prior("lengthscale_prior", make_prior(kind, l0), lambda m: m.lengthscale,
                        lambda m, v: m._set_lengthscale(v))


def laplace_evidence(model, names, generator, K):
    """Laplace samples of the hyperparameter posterior of ``names`` and its log marginal likelihood."""
    import torch

    from roial_torch.mlls.hyperparameter_posterior import LogHyperparameterPosterior, _positive_definite_covariance

    post = LogHyperparameterPosterior(model, names)
    mode = post.mode()
    cov = _positive_definite_covariance(post.negated_hessian(mode))
    chol = torch.linalg.cholesky(cov)
    D = mode.numel()
    log_z = post.log_prob(mode) + 0.5 * D * math.log(2 * math.pi) + torch.log(torch.diagonal(chol)).sum().item()
    z = torch.randn(K, D, generator=generator, dtype=torch.float64)
    return post.split(mode + z @ chol.T), log_z


def bma_samples(model, K, generator):
    """``K`` members: the spike (lengthscales at the model's) and the slab (lengthscales sampled), as
    many of each as their posterior weights say (prior odds 1:1, Laplace evidences)."""
    import torch

    spike, log_z_spike = laplace_evidence(model, NOISES, generator, K)
    slab, log_z_slab = laplace_evidence(model, ALL, generator, K)
    w = 1.0 / (1.0 + math.exp(min(max(log_z_slab - log_z_spike, -50.0), 50.0)))
    n_spike = int(round(K * w))
    ls = model.covar_module.base_kernel.lengthscale.detach().reshape(1, -1).expand(K, -1)
    spike["lengthscales"] = ls.clone()
    values = {k: torch.cat([spike[k][:n_spike], slab[k][: K - n_spike]]) for k in slab}
    summary = {"spike_weight": w, "log_z_spike": log_z_spike, "log_z_slab": log_z_slab,
               "lengthscales": {"median": torch.quantile(values["lengthscales"], 0.5, dim=0).tolist()}}
    return values, summary


def loo_label_log_predictive(fb):
    r"""``[K] x n_o``: each member's approximate leave-one-out log predictive of each label, by its Laplace
    posterior with that label's site removed: the marginal :math:`N(\hat f_i, \sigma_i^2)`, the site's
    curvature :math:`w_i` and gradient :math:`g_i` at the MAP, the cavity :math:`\sigma_{-i}^2 = \sigma_i^2 /
    (1 - w_i \sigma_i^2)`, :math:`\mu_{-i} = \hat f_i - \sigma_{-i}^2 g_i`, and
    :math:`\log \int p(y_i \mid f) N(f; \mu_{-i}, \sigma_{-i}^2) df` by 32-point Gauss-Hermite quadrature."""
    import numpy as np
    import torch

    st = fb.laplace_state()
    L, C, f = st.L, st.C, st.f
    A = torch.linalg.solve_triangular(C, L.transpose(-1, -2).expand(C.shape), upper=False)  # C^-1 L^T
    var = (A * A).sum(-2)  # diag(L H^-1 L^T), H = C C^T
    idx, labels = fb.ordinal_indices, fb.ordinal_labels
    ordinal = fb.likelihood.ordinal
    fi, s2 = f[..., idx], var[..., idx]
    _, g, w = ordinal.derivatives(fi, labels)
    s2_cav = s2 / (1 - w * s2)
    mu_cav = fi - s2_cav * g
    x, wts = np.polynomial.hermite_e.hermegauss(32)
    log_w = torch.as_tensor(np.log(wts / math.sqrt(2 * math.pi)), dtype=f.dtype)
    terms = torch.stack([ordinal.log_likelihood(mu_cav + s2_cav.sqrt() * float(xq), labels) + log_w[q]
                         for q, xq in enumerate(x)])
    return torch.logsumexp(terms, 0)


def _two_models(model, K, generator):
    """``learn-all``'s two models' Laplace draws (M2 all learned first, then M1 with the guess kept, as
    :func:`~roial_torch.mlls.sample_model_average` draws them): ``(kept, learned, kept_values)``."""
    from roial_torch.mlls.hyperparameter_posterior import sample_hyperparameters

    learned = sample_hyperparameters(model, K, names=ALL, generator=generator)
    kept = sample_hyperparameters(model, K, names=NOISES, generator=generator)
    guess = model.covar_module.base_kernel.lengthscale.detach().reshape(1, -1).expand(K, -1).clone()
    return kept, learned, {**kept.values, "lengthscales": guess}


def _reweighted(kept, learned, kept_values, logit, K, diagnostics):
    """The two models' members, round(K P(M1)) of M1's first, with P(M1) the logistic of ``logit``; the
    learner's ``(samples, summary)``."""
    import torch

    from roial_torch.mlls.hyperparameter_posterior import HyperparameterSamples

    p1 = 1.0 / (1.0 + math.exp(-logit)) if logit > -700 else 0.0
    k1 = int(round(K * p1))
    values = {n: torch.cat([kept_values[n][:k1], learned.values[n][k1:]]) for n in ALL}
    diag = {"fixed_probability": p1, **diagnostics, "log_marginal_fixed": kept.diagnostics["log_marginal"],
            "log_marginal_learned": learned.diagnostics["log_marginal"]}
    samples = HyperparameterSamples(values, "laplace", learned.mode, learned.covariance, diag)
    return samples, {**diag, "lengthscales": {"median": torch.quantile(values["lengthscales"], 0.5, dim=0).tolist()}}


def loo_model_average(model, K, generator, temperature=1.0):
    """``learn-all``'s two models (M1 the guess kept, M2 all learned; the same draws), weighted by their
    leave-one-out label log predictive (pseudo-BMA, prior odds 1:1) instead of their Laplace evidence."""
    import torch

    from roial_torch.models.fully_bayesian import load_hyperparameter_samples

    kept, learned, kept_values = _two_models(model, K, generator)

    def elpd(values):
        lp = loo_label_log_predictive(load_hyperparameter_samples(model, values))
        return (torch.logsumexp(lp, 0) - math.log(lp.shape[0])).sum().item()

    e1, e2 = elpd(kept_values), elpd(learned.values)
    return _reweighted(kept, learned, kept_values, temperature * (e1 - e2), K, {"elpd_fixed": e1, "elpd_learned": e2})


def ep_model_average(model, K, generator):
    """``learn-all``'s two models (the same draws), weighted by their marginal likelihoods with EP's log evidence
    at each model's mode in place of the Laplace one (``benchmarks/ep_evidence.py``; the Laplace approximation of
    the hyperparameter posterior around the same modes, with the same Hessians)."""
    import torch

    from ep_evidence import ep_log_evidence
    from roial_torch.hyperparameters import set_positive_values
    from roial_torch.mlls import LaplaceMarginalLogLikelihood
    from roial_torch.mlls.hyperparameter_posterior import LogHyperparameterPosterior

    kept, learned, kept_values = _two_models(model, K, generator)

    def ep_marginal(samples, names):
        m = model._copy()
        values = LogHyperparameterPosterior(m, names).split(samples.mode)
        set_positive_values(m, {k: v.reshape(-1) for k, v in values.items()})
        with torch.no_grad():
            lap = LaplaceMarginalLogLikelihood(m).log_evidence_value().item()
            st = m.laplace_state()
            ep = ep_log_evidence(st.L @ st.L.T, m.ordinal_indices, m.ordinal_labels, m.comparisons,
                                 m.likelihood.ordinal, m.likelihood.preference)[0]
        return samples.diagnostics["log_marginal"] - lap + ep, ep - lap

    z1, d1 = ep_marginal(kept, NOISES)
    z2, d2 = ep_marginal(learned, ALL)
    return _reweighted(kept, learned, kept_values, z1 - z2, K,
                       {"ep_minus_laplace_fixed": d1, "ep_minus_laplace_learned": d2})


def multistart_mode(model, factors):
    """M2's log-space start: the mode of highest density among searches from the model's values and from its
    lengthscales times each factor (the noises at the model's values)."""
    from roial_torch.mlls.hyperparameter_posterior import LogHyperparameterPosterior

    post = LogHyperparameterPosterior(model, ALL)
    base = post.current()
    d = model.covar_module.base_kernel.lengthscale.numel()
    best, best_lp, found = None, -math.inf, []
    for factor in (1.0, *factors):
        start = base.clone()
        start[-d:] += math.log(factor)
        mode = post.mode(start)
        lp = post.log_prob(mode)
        found.append((factor, lp))
        if lp > best_lp:
            best, best_lp = mode, lp
    return best, found


class ScaledLogPosterior:
    r"""The log posterior of ``(theta_rest, s)``: ``names`` learned, ``scaled``'s log values at the model's
    (the guess) plus one common ``s``, whose prior is ``InverseSquaredHalfCauchyPrior(1)`` on ``exp(s)``
    (in log space, with its Jacobian ``s``) in place of the scaled coordinates' own priors and Jacobians."""

    def __init__(self, model, names, scaled="lengthscales", scale_prior="scale"):
        import torch

        from roial_torch.hyperparameters import prior_entry
        from roial_torch.mlls.hyperparameter_posterior import LogHyperparameterPosterior
        from roial_torch.models.priors import InverseSquaredHalfCauchyPrior as Ishc

        self.full = LogHyperparameterPosterior(model, names)
        sizes = self.full.sizes
        slots = dict(zip(names, torch.split(torch.arange(sum(sizes)), sizes)))
        self.idx = slots[scaled]
        self.rest = torch.cat([slots[n] for n in names if n != scaled])
        self.guess = self.full.current()[self.idx].clone()
        entry = prior_entry(self.full.model, scaled)
        self.prior = None if entry is None else entry[1]
        self.shape = None if entry is None else entry[2](entry[0]).shape
        self.scale_prior = Ishc(torch.ones((), dtype=self.guess.dtype))
        self.kind = scale_prior
        if scale_prior == "line":  # log of the normaliser of the product of the coordinates' terms along s
            with torch.no_grad():
                self.log_normaliser = self._log_normaliser()
        self.evaluations = 0

    @property
    def dim(self):
        return self.rest.numel() + 1

    def theta(self, z):
        import torch

        z = torch.as_tensor(z)
        t = torch.empty(*z.shape[:-1], self.full.dim, dtype=z.dtype)
        t[..., self.rest] = z[..., :-1]
        t[..., self.idx] = self.guess + z[..., -1:]
        return t

    def _coordinates(self, s):
        """The scaled coordinates' prior + Jacobian terms at ``log guess + s`` (differentiable in ``s``)."""
        u = self.guess + s
        out = u.sum()
        if self.prior is not None:
            out = out + self.prior.log_prob(u.exp().reshape(self.shape)).sum()
        return out

    def _log_normaliser(self):
        import torch

        grid = torch.linspace(-25, 25, 200001, dtype=self.guess.dtype)
        u = self.guess.reshape(1, -1) + grid.reshape(-1, 1)
        terms = u.sum(-1)
        if self.prior is not None:
            terms = terms + self.prior.log_prob(u.exp()).sum(-1)
        return (torch.logsumexp(terms, 0) + math.log(grid[1] - grid[0])).item()

    def _replaced(self, s):
        """The scaled coordinates' prior + Jacobian terms replaced by ``s``'s, differentiable in ``s``: with
        ``"line"`` they stay, divided by their integral over ``s``."""
        if self.kind == "line":
            return -self.log_normaliser + 0 * s
        return self.scale_prior.log_prob(s.exp()) + s - self._coordinates(s)

    def log_prob(self, z):
        import torch

        self.evaluations += 1
        value = self.full.log_prob(self.theta(z))
        with torch.no_grad():
            return value + self._replaced(torch.as_tensor(z)[-1]).item()

    def log_prob_and_gradient(self, z):
        import torch

        self.evaluations += 1
        value, grad = self.full.log_prob_and_gradient(self.theta(z))
        s = torch.as_tensor(z)[-1].detach().clone().requires_grad_(True)
        r = self._replaced(s)
        (ds,) = torch.autograd.grad(r, s)
        out = torch.cat([grad[self.rest], (grad[self.idx].sum() + ds).reshape(1)])
        return value + r.item(), out

    def split(self, z):
        return self.full.split(self.theta(z))


def _laplace_of(density, start, K, generator):
    """Laplace samples of ``density`` from its mode (searched from ``start``), the mode, and its log marginal."""
    import torch

    from roial_torch.mlls.hyperparameter_posterior import (
        _positive_definite_covariance,
        log_density_mode,
        negated_hessian,
    )

    mode = log_density_mode(density.log_prob_and_gradient, start)
    cov = _positive_definite_covariance(negated_hessian(density.log_prob_and_gradient, mode))
    chol = torch.linalg.cholesky(cov)
    D = mode.numel()
    log_z = density.log_prob(mode) + 0.5 * D * math.log(2 * math.pi) + torch.log(torch.diagonal(chol)).sum().item()
    z = torch.randn(K, D, generator=generator, dtype=torch.float64).to(mode.dtype)
    return density.split(mode + z @ chol.T), mode, log_z


def largest_remainder(K, probabilities):
    """Integer counts summing to ``K``, ``floor(K p)`` each plus one for the largest remainders."""
    raw = [K * p for p in probabilities]
    counts = [int(math.floor(x)) for x in raw]
    order = sorted(range(len(raw)), key=lambda i: -(raw[i] - counts[i]))
    for i in order[: K - sum(counts)]:
        counts[i] += 1
    return counts


def scaled_average_draws(model, K, generator, scale_prior="scale"):
    """Each model's ``K`` Laplace draws (M1 the guess, Ms the guess times exp(s), M2 all learned) and its
    log marginal; M2's and M1's are drawn as ``sample_model_average`` draws them (the same draws)."""
    import torch

    from roial_torch.mlls.hyperparameter_posterior import sample_hyperparameters

    start_time = time.perf_counter()
    learned = sample_hyperparameters(model, K, names=ALL, generator=generator)
    mu, cov = learned.mode, learned.covariance
    d = learned.values["lengthscales"].shape[-1]
    D = mu.numel()
    f_idx, r_idx = torch.arange(D - d, D), torch.arange(D - d)
    guess = model.covar_module.base_kernel.lengthscale.detach().reshape(-1)
    gain = torch.linalg.solve(cov[f_idx][:, f_idx], cov[f_idx][:, r_idx]).T
    start = mu[r_idx] + gain @ (guess.log().to(mu) - mu[f_idx])
    kept = sample_hyperparameters(model, K, names=NOISES, generator=generator, start=start)
    kept_values = dict(kept.values)
    kept_values["lengthscales"] = guess.reshape(1, -1).expand(K, -1).clone()
    scaled_post = ScaledLogPosterior(model, ALL, scale_prior=scale_prior)
    scaled_values, scaled_mode, log_zs = _laplace_of(
        scaled_post, torch.cat([kept.mode, torch.zeros(1, dtype=kept.mode.dtype)]), K, generator)
    log_z = [kept.diagnostics["log_marginal"], log_zs, learned.diagnostics["log_marginal"]]
    return {"draws": (kept_values, scaled_values, dict(learned.values)), "log_z": log_z,
            "scale": math.exp(scaled_mode[-1].item()), "sampler_seconds": time.perf_counter() - start_time}


def combine_average(draws, prior, K):
    """The members: ``largest_remainder(K, P(M | D))`` of each model's draws, ``P`` the softmax of
    ``log prior + log Z``."""
    import torch

    logits = torch.tensor([math.log(p) + z for p, z in zip(prior, draws["log_z"])], dtype=torch.float64)
    probs = torch.softmax(logits, 0).tolist()
    counts = largest_remainder(K, probs)
    values = {n: torch.cat([m[n][:k] for m, k in zip(draws["draws"], counts)]) for n in ALL}
    summary = {"fixed_probability": probs[0], "scaled_probability": probs[1], "learned_probability": probs[2],
               "members": counts, "log_z": draws["log_z"], "scale": draws["scale"],
               "sampler_seconds": draws["sampler_seconds"],
               "lengthscales": {"median": torch.quantile(values["lengthscales"], 0.5, dim=0).tolist()}}
    return values, summary


def unit_setup(condition: str, function: int):
    """One unit's ``(benchmark, truth, preset, seed, user)``: the condition's users and model settings, the
    function's truth, and ``user()`` a fresh simulated user of that function (the same answers each time)."""
    from roial_torch.loop.seeds import derived_seed
    from roial_torch.presets import DEFAULT
    from roial_torch.simulation.runner import function_truth

    bench = _benchmark(condition)
    truth = function_truth(bench, function, 10)
    c_o, c_p = _user_noise(condition)
    preset = DEFAULT.replace(lengthscales=model_lengthscale(condition))
    if condition == "lambda+0.45":
        preset = preset.replace(roi_lambda=0.45, acquisition="roial")
    seed = derived_seed(0, "learning-lengthscales", condition, function)

    def user():
        return bench.user(function, seed=seed, ordinal_noise=c_o, preference_noise=c_p, thresholds=truth.thresholds)

    return bench, truth, preset, seed, user


def run_unit(condition: str, function: int, trials: int, policies: tuple[str, ...]) -> list[dict]:
    import torch

    torch.set_num_threads(1)
    from roial_torch.loop import ROIAL
    from roial_torch.loop.learning import HyperparameterLearner
    from roial_torch.loop.seeds import generator as seeded_generator
    from roial_torch.loop.validation import predict_labels
    from roial_torch.models import LaplaceConvergenceWarning
    from roial_torch.presets import PAPER_SIMULATION, HyperparameterPolicy
    from roial_torch.simulation.runner import run_trials

    class PriorLearner(HyperparameterLearner):
        """A learner whose fits and samples see the policy's lengthscale prior (on a copy)."""

        def __init__(self, policy, seed, prior, bma=False, multistart=None, prior_probability=None, average3=None,
                     scale_prior="scale", loo=None, ep=False):
            super().__init__(policy, seed)
            self.loo, self.ep = loo, ep
            self.prior, self.bma, self.multistart = prior, bma, multistart
            self.prior_probability = prior_probability
            self.average3, self.scale_prior = average3, scale_prior
            self.starts = None

        def _fit_map(self, model, *, in_place):
            if in_place:
                return super()._fit_map(model, in_place=True)
            copy = model._copy()
            set_lengthscale_prior(copy.covar_module, self.prior)
            return super()._fit_map(copy, in_place=True)

        def _sample(self, model, n):
            copy = model._copy()
            set_lengthscale_prior(copy.covar_module, self.prior)
            if self.ep:
                return ep_model_average(copy, self.policy.num_samples, seeded_generator(self.seed, "hyperparameters", n))
            if self.loo is not None:
                return loo_model_average(copy, self.policy.num_samples,
                                         seeded_generator(self.seed, "hyperparameters", n), self.loo)
            if self.multistart or self.prior_probability is not None:
                from roial_torch.mlls.hyperparameter_posterior import sample_model_average

                start = None
                if self.multistart:
                    start, self.starts = multistart_mode(copy, self.multistart)
                odds = {} if self.prior_probability is None else {"prior_probability": self.prior_probability}
                samples = sample_model_average(copy, self.policy.num_samples, fixed_or_learned=self.policy.fixed_or_learned,
                                               names=self.policy.names, method=self.policy.method,
                                               generator=seeded_generator(self.seed, "hyperparameters", n), start=start,
                                               **odds)
                return samples, {"fixed_probability": samples.diagnostics["fixed_probability"],
                                 "lengthscales": {"median": torch.quantile(samples.values["lengthscales"], 0.5, dim=0).tolist()}}
            if self.average3 is not None:  # one computation per snapshot (refresh_seconds: the first variant's)
                key = (id(model), n, self.scale_prior)
                if key not in shared3:
                    shared3[key] = scaled_average_draws(copy, self.policy.num_samples,
                                                        seeded_generator(self.seed, "hyperparameters", n),
                                                        self.scale_prior)
                return combine_average(shared3[key], self.average3, self.policy.num_samples)
            if not self.bma:
                return super()._sample(copy, n)
            return bma_samples(copy, self.policy.num_samples, seeded_generator(self.seed, "hyperparameters", n))

    shared3: dict = {}  # the snapshot's id -> its three models' draws, shared by the prior-odds variants

    bench, truth, preset, seed, user = unit_setup(condition, function)

    roi = truth.labels > 0

    def errors(model) -> dict:
        e = (predict_labels(model, truth.U) - truth.labels).abs().double()
        return {"label_error": float(e.mean()), "label_error_roi": float(e[roi].mean())}

    def counted(fn):
        """``fn()`` and the LaplaceConvergenceWarnings it raised (every one, none hidden)."""
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", LaplaceConvergenceWarning)
            out = fn()
        return out, sum(issubclass(w.category, LaplaceConvergenceWarning) for w in caught)

    def run(loop, learners=None, at=(20, 40, 80)):
        (roa, seconds, roa_at), loop_warnings = counted(lambda: _run(loop, learners, at))
        return roa, seconds, roa_at, loop_warnings

    def _run(loop, learners=None, at=(20, 40, 80)):
        roa, seconds, roa_at = 0, 0.0, {}
        for record in run_trials(loop, user(), trials, true_labels=truth.labels):
            seconds += record.seconds
            roa += int(record.true_label == 0)
            for learner in (learners or {}).values():
                learner.note(loop.num_training_trials, loop.query_model, trial_index=loop.num_trials - 1)
            if loop.num_trials in at:
                roa_at[loop.num_trials] = roa
        return roa, seconds, roa_at

    def spec_policy(spec):
        keys = ("mode", "learn", "queries", "start_after", "method", "fixed_or_learned")
        return HyperparameterPolicy(**{k: (tuple(spec[k]) if k == "learn" else spec[k]) for k in keys if k in spec})

    rows = []
    base = {"condition": condition, "function": function, "trials": trials}
    shared = [p for p in policies if p in POLICIES and POLICIES[p].get("queries", "fixed") == "fixed"]
    if shared:
        loop = ROIAL(bench.space, preset=preset, hyperparameters="fixed", seed=seed)
        learners = {p: PriorLearner(spec_policy(POLICIES[p]), seed, POLICIES[p].get("prior"), POLICIES[p].get("bma", False),
                                    POLICIES[p].get("multistart"), POLICIES[p].get("prior_probability"),
                                    POLICIES[p].get("average3"), POLICIES[p].get("scale_prior", "scale"),
                                    POLICIES[p].get("loo"), POLICIES[p].get("ep", False))
                    for p in shared}
        roa, seconds, roa_at, loop_warnings = run(loop, learners)
        for p, learner in learners.items():
            start = time.perf_counter()
            model, refresh_warnings = counted(lambda: learner.prediction_model(loop.query_model))
            err = errors(model)
            last = next((r for r in reversed(learner.refreshes) if "values" in r), None)
            ls = None
            if last is not None and "lengthscales" in last["values"]:
                v = last["values"]["lengthscales"]
                ls = v["median"] if isinstance(v, dict) else v
            rows.append({**base, "policy": p, **err, "roa": roa, "roa_at": roa_at, "loop_seconds": seconds,
                         "refresh_seconds": sum(r["seconds"] for r in learner.refreshes),
                         "failed": sum("failed" in r for r in learner.refreshes), "lengthscales": ls,
                         "spike_weight": (last or {}).get("values", {}).get("spike_weight",
                                                                            (last or {}).get("values", {}).get("fixed_probability")),
                         "values": _medians((last or {}).get("values")),
                         **{k: (last or {}).get("values", {}).get(k) for k in
                            ("scaled_probability", "learned_probability", "members", "scale", "sampler_seconds")
                            if k in (last or {}).get("values", {})},
                         "laplace_warnings": loop_warnings + refresh_warnings,
                         "starts": learner.starts,
                         "predict_seconds": time.perf_counter() - start})
    for p in policies:
        spec = POLICIES.get(p, {})
        if spec.get("queries", "fixed") != "learned":
            continue
        loop = ROIAL(bench.space, preset=preset, hyperparameters=spec_policy(spec), seed=seed)
        set_lengthscale_prior(loop._setup.covar_module, spec.get("prior"))
        roa, seconds, roa_at, loop_warnings = run(loop)
        report = loop.hyperparameter_report()
        last = report["last"]
        ls = last["values"].get("lengthscales") if last else None
        model, final_warnings = counted(lambda: loop.model)
        rows.append({**base, "policy": p, **errors(model), "roa": roa, "roa_at": roa_at,
                     "loop_seconds": seconds, "refresh_seconds": report["seconds"], "failed": report["failed"],
                     "laplace_warnings": loop_warnings + final_warnings,
                     "lengthscales": ls, "predict_seconds": 0.0})
    if "paper-method" in policies and condition == "ls-default":
        loop = ROIAL(bench.space, preset=PAPER_SIMULATION, seed=seed)
        roa, seconds, roa_at, loop_warnings = run(loop)
        rows.append({**base, "policy": "paper-method", **errors(loop.model), "roa": roa, "roa_at": roa_at,
                     "loop_seconds": seconds, "refresh_seconds": 0.0, "failed": 0, "lengthscales": None,
                     "laplace_warnings": loop_warnings, "predict_seconds": 0.0})
    return rows


def _medians(values):
    """The learned values of a refresh, a posterior's as its medians (JSON)."""
    if not values:
        return None
    out = {}
    for k, v in values.items():
        if isinstance(v, dict):
            v = v.get("median")
        if isinstance(v, (int, float, list)):
            out[k] = v
    return out


def _ms(v):
    if len(v) < 2:
        return "n/a"
    m = sum(v) / len(v)
    se = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1) / len(v))
    return f"{m:+.3f} ± {se:.3f}"


def summary(paths: list[Path], metric: str, reference: str = "map") -> str:
    rows = [json.loads(line) for path in paths if path.exists() for line in path.read_text().splitlines() if line]
    known = (*POLICIES, "paper-method")
    policies = [p for p in known if any(r["policy"] == p for r in rows)]
    out = [f"| condition | {' | '.join(policies)} |", "|---" * (len(policies) + 1) + "|"]
    for condition in CONDITIONS:
        by: dict = {}
        for r in rows:
            if r["condition"] == condition and r.get(metric) is not None:
                by.setdefault(r["policy"], {})[r["function"]] = r[metric]
        if not by:
            continue
        cells = []
        for p in policies:
            if p not in by:
                cells.append("")
                continue
            v = list(by[p].values())
            cell = f"{sum(v) / len(v):.3f}"
            if p != reference and reference in by:
                d = [by[p][f] - by[reference][f] for f in by[p] if f in by[reference]]
                cell += f" ({_ms(d)}, n={len(d)})"
            cells.append(cell)
        out.append(f"| {condition} | {' | '.join(cells)} |")
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--conditions", default=",".join(CONDITIONS))
    parser.add_argument("--functions", type=int, default=30)
    parser.add_argument("--first", type=int, default=30)
    parser.add_argument("--trials", type=int, default=80)
    parser.add_argument("--policies", default=",".join(POLICIES))
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", default="benchmarks/results/learning_lengthscales.jsonl")
    parser.add_argument("--summary", nargs="*", metavar="JSONL")
    parser.add_argument("--reference", default="map")
    args = parser.parse_args()
    out = Path(args.out)
    if args.summary is not None:
        paths = [Path(p) for p in args.summary] or [out]
        # spike_weight: P(M1 | D) of a model average; scaled_probability: P(Ms | D) of the three-model ones
        for metric in ("label_error_roi", "label_error", "roa", "laplace_warnings", "spike_weight",
                       "scaled_probability", "refresh_seconds", "sampler_seconds"):
            print(f"\n{metric}: mean (paired difference from {args.reference} ± se, n)\n")
            print(summary(paths, metric, args.reference))
        return
    out.parent.mkdir(parents=True, exist_ok=True)
    done = set()
    if out.exists():
        for line in out.read_text().splitlines():
            r = json.loads(line)
            done.add((r["condition"], r["function"], r["policy"]))
    policies = tuple(args.policies.split(","))
    units = []
    for c in args.conditions.split(","):
        for f in range(args.first, args.first + args.functions):
            todo = tuple(p for p in policies if (c, f, p) not in done
                         and not (p == "paper-method" and c != "ls-default"))
            if todo:
                units.append((c, f, args.trials, todo))
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(run_unit, *u) for u in units]
        for fut in as_completed(futures):
            try:
                rows = fut.result()
            except Exception as err:  # one unit's failure is reported; the others' results are kept
                print(f"a unit failed: {type(err).__name__}: {err}", flush=True)
                continue
            with out.open("a") as fh:
                for r in rows:
                    fh.write(json.dumps(r) + "\n")
    for metric in ("label_error_roi", "label_error", "roa", "laplace_warnings"):
        print(f"\n{metric}\n")
        print(summary([out], metric, args.reference))


if __name__ == "__main__":
    main()
