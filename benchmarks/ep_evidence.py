"""Expectation propagation's log evidence against the Laplace one (issue 27: does the Laplace evidence prefer
short lengthscales?). Research, not the library.

EP for the ordinal + preference GP: one site per label (on f_j) and per comparison (on f_a - f_b), parallel
damped updates (0.5), tilted moments by 96-point Gauss-Hermite quadrature, the posterior recomputed densely
(n ~ 100), the log evidence in its standard form (the sites' normalisers times the Gaussian integral).

- ``--check``: EP and Laplace against a brute-force 2-D integral (1201^2 grid) on two-datapoint problems.
- ``--scan COND:F ...``: the grid's loop (benchmarks/learning_lengthscales.py: condition, function) run to
  trial 80, the noises at the MAP with the model's lengthscales (M1's mode), then the log evidence of both
  along a common lengthscale 0.05-0.3.
- ``--importance COND:F``: importance sampling of the exact evidence (400,000 multivariate-t draws, 5 dof)
  from EP's and from Laplace's Gaussian, at three lengthscales.

Run: ``python benchmarks/ep_evidence.py --check --scan ls-default:60 ls-default:66 ls-right:60 ls-half:60``.
"""

from __future__ import annotations

import argparse
import math
import warnings

import numpy as np
import torch

D = torch.float64
GRID = (0.05, 0.075, 0.1, 0.125, 0.15, 0.2, 0.25, 0.3)


def ep_log_evidence(K, ord_idx, labels, comps, ordinal, preference, *, iterations=200, damping=0.5, nodes=96, tol=1e-8,
                    return_posterior=False):
    r"""EP's :math:`\log Z` of labels ``labels`` at datapoints ``ord_idx`` and comparisons ``comps`` (``[winner,
    loser]`` rows) under the prior :math:`N(0, K)`; with ``return_posterior`` also EP's mean and covariance.

    Returns ``(log Z, iterations, last largest change of a site parameter[, mean, covariance])``.
    """
    n = K.shape[0]
    no, npref = ord_idx.numel(), comps.shape[0]
    A = torch.zeros(no + npref, n, dtype=D)
    A[torch.arange(no), ord_idx] = 1.0
    A[no + torch.arange(npref), comps[:, 0]] += 1.0
    A[no + torch.arange(npref), comps[:, 1]] -= 1.0
    m = no + npref
    x, w = np.polynomial.hermite_e.hermegauss(nodes)
    x = torch.as_tensor(x, dtype=D)
    logw = torch.as_tensor(np.log(w / math.sqrt(2 * math.pi)), dtype=D)
    lab = labels.unsqueeze(-1).expand(no, nodes)

    def site_logp(u):  # u: m x Q
        out = torch.empty_like(u)
        out[:no] = ordinal.log_likelihood(u[:no], lab)
        out[no:] = preference.log_likelihood(u[no:])
        return out

    LK = torch.linalg.cholesky(K)
    Kinv = torch.cholesky_inverse(LK)
    tau = torch.zeros(m, dtype=D)
    nu = torch.zeros(m, dtype=D)

    def posterior(tau, nu):
        P = Kinv + A.T @ (tau[:, None] * A)
        LP = torch.linalg.cholesky(P)
        Sigma = torch.cholesky_inverse(LP)
        mu = Sigma @ (A.T @ nu)
        return Sigma, mu, LP

    for it in range(iterations):
        Sigma, mu, LP = posterior(tau, nu)
        ms = A @ mu
        vs = ((A @ Sigma) * A).sum(-1)
        tc = 1 / vs - tau
        nc = ms / vs - nu
        ok = tc > 0
        mc = nc / tc
        sc = (1 / tc).sqrt()
        u = mc[:, None] + sc[:, None] * x
        lp = site_logp(u) + logw
        logZ = torch.logsumexp(lp, -1)
        p = (lp - logZ[:, None]).exp()
        mean = (p * u).sum(-1)
        var = (p * (u - mean[:, None]) ** 2).sum(-1)
        tn = 1 / var - tc
        nn = mean / var - nc
        tn = torch.where(ok, tn.clamp_min(1e-12), tau)
        nn = torch.where(ok, nn, nu)
        new_tau = (1 - damping) * tau + damping * tn
        new_nu = (1 - damping) * nu + damping * nn
        delta = max((new_tau - tau).abs().max().item(), (new_nu - nu).abs().max().item())
        tau, nu = new_tau, new_nu
        if delta < tol:
            break
    Sigma, mu, LP = posterior(tau, nu)
    ms = A @ mu
    vs = ((A @ Sigma) * A).sum(-1)
    tc = 1 / vs - tau
    nc = ms / vs - nu
    mc, s2c = nc / tc, 1 / tc
    u = mc[:, None] + s2c.sqrt()[:, None] * x
    logZs = torch.logsumexp(site_logp(u) + logw, -1)
    # log of  int exp(-tau u^2/2 + nu u) N(u; mc, s2c) du
    log_int = (-0.5 * torch.log1p(tau * s2c) + (nu + mc / s2c) ** 2 / (2 * (tau + 1 / s2c)) - mc ** 2 / (2 * s2c))
    log_site_consts = (logZs - log_int).sum()
    b = A.T @ nu
    log_gauss = (-torch.log(torch.diagonal(LK)).sum() - torch.log(torch.diagonal(LP)).sum() + 0.5 * b @ (Sigma @ b))
    if return_posterior:
        return (log_site_consts + log_gauss).item(), it + 1, delta, mu, Sigma
    return (log_site_consts + log_gauss).item(), it + 1, delta


def check() -> None:
    from roial_torch.hyperparameters import set_positive_values
    from roial_torch.mlls import LaplaceMarginalLogLikelihood
    from roial_torch.models import OrdinalPreferenceGP

    X = torch.tensor([[0.2, 0.3], [0.5, 0.6]], dtype=D)
    print("| c_o | c_p | labels | brute force | EP | Laplace |")
    print("|---|---|---|---|---|---|")
    for c_o, c_p, labels, comps in ((0.1, 0.02, [1, 3], [[1, 0]]), (0.3, 0.1, [2, 2], [[0, 1]]),
                                    (0.05, 0.02, [0, 4], [[1, 0]])):
        labels, comps = torch.tensor(labels), torch.tensor(comps)
        m = OrdinalPreferenceGP(X, torch.arange(2), labels, comps)
        set_positive_values(m, {"ordinal_noise": torch.tensor([c_o], dtype=D),
                                "preference_noise": torch.tensor([c_p], dtype=D)})
        with torch.no_grad():
            lap = LaplaceMarginalLogLikelihood(m).log_evidence_value().item()
        st = m.laplace_state()
        g = torch.linspace(-6, 6, 1201, dtype=D)
        F1, F2 = torch.meshgrid(g, g, indexing="ij")
        F = torch.stack([F1.reshape(-1), F2.reshape(-1)], -1)
        z = F @ torch.linalg.inv(st.L).T
        log_prior = -0.5 * (z * z).sum(-1) - math.log(2 * math.pi) - torch.log(torch.diagonal(st.L)).sum()
        ll = (m.likelihood.ordinal.log_likelihood(F, labels.expand(F.shape[0], 2)).sum(-1)
              + m.likelihood.preference.log_likelihood(F[:, comps[0, 0]] - F[:, comps[0, 1]]))
        brute = (torch.logsumexp(log_prior + ll, 0) + 2 * math.log((g[1] - g[0]).item())).item()
        ep, _, _ = ep_log_evidence(st.L @ st.L.T, torch.arange(2), labels, comps, m.likelihood.ordinal,
                                   m.likelihood.preference)
        print(f"| {c_o} | {c_p} | {labels.tolist()} | {brute:.4f} | {ep:.4f} | {lap:.4f} |")


def _loop_model(spec: str):
    """``COND:F``'s loop (learning_lengthscales.py's unit: the condition's users and settings, fixed
    hyperparameters) at trial 80, as a model with the noises at their MAP given its lengthscales."""
    from learning_lengthscales import NOISES, unit_setup  # benchmarks/ on sys.path

    from roial_torch.hyperparameters import set_positive_values
    from roial_torch.loop import ROIAL
    from roial_torch.mlls.hyperparameter_posterior import LogHyperparameterPosterior
    from roial_torch.simulation.runner import run_trials

    cond, f = spec.split(":")
    bench, truth, preset, seed, user = unit_setup(cond, int(f))
    loop = ROIAL(bench.space, preset=preset, hyperparameters="fixed", seed=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in run_trials(loop, user(), 80, true_labels=truth.labels):
            pass
    model = loop.query_model
    post = LogHyperparameterPosterior(model, NOISES)
    m = model._copy()
    set_positive_values(m, {k: v.reshape(-1) for k, v in post.split(post.mode()).items()})
    return m


def _both(m, l):
    from roial_torch.hyperparameters import set_positive_values
    from roial_torch.mlls import LaplaceMarginalLogLikelihood

    set_positive_values(m, {"lengthscales": torch.full((m.datapoints.shape[-1],), l, dtype=D)})
    with torch.no_grad():
        lap = LaplaceMarginalLogLikelihood(m).log_evidence_value().item()
        st = m.laplace_state()
        out = ep_log_evidence(st.L @ st.L.T, m.ordinal_indices, m.ordinal_labels, m.comparisons,
                              m.likelihood.ordinal, m.likelihood.preference, return_posterior=True)
    return lap, out, st


def scan(specs) -> None:
    for spec in specs:
        m = _loop_model(spec)
        rows = [(l, *_both(m, l)) for l in GRID]
        best_lap = max(rows, key=lambda r: r[1])[0]
        best_ep = max(rows, key=lambda r: r[2][0])[0]
        print(f"\n{spec} (n = {m.num_datapoints}; the noises at M1's mode): the largest evidence at "
              f"lengthscale {best_lap} (Laplace), {best_ep} (EP)\n")
        print("| lengthscale | Laplace | EP | EP - Laplace | EP iterations |")
        print("|---|---|---|---|---|")
        for l, lap, (ep, its, _, _, _), _ in rows:
            print(f"| {l} | {lap:.2f} | {ep:.2f} | {ep - lap:+.2f} | {its} |", flush=True)


@torch.no_grad()
def importance(spec, draws=400_000, dof=5.0) -> None:
    from roial_torch.mlls.hyperparameter_posterior import pareto_smoothed_weights
    from roial_torch.models.laplace import log_likelihood

    m = _loop_model(spec)
    print(f"\n{spec}: importance sampling of the exact log evidence ({draws} multivariate-t draws, {dof:g} dof)\n")
    print("| lengthscale | Laplace | EP | IS from EP's Gaussian (Pareto k, ESS) | IS from Laplace's Gaussian (Pareto k, ESS) |")
    print("|---|---|---|---|---|")
    for l in (0.05, 0.1, 0.2):
        lap, (ep, _, _, mu, Sigma), st = _both(m, l)
        n = mu.numel()
        A = torch.linalg.solve_triangular(st.C, st.L.T, upper=False)
        cells = []
        for mean, cov in ((mu, Sigma), (st.f, A.T @ A)):
            Lc = torch.linalg.cholesky(cov)
            g = torch.Generator().manual_seed(0)
            lws = []
            for _ in range(8):
                z = torch.randn(draws // 8, n, generator=g, dtype=D)
                chi = torch.distributions.Chi2(torch.tensor(dof, dtype=D)).sample((draws // 8,))
                t = z * torch.sqrt(dof / chi)[:, None]
                fs = mean + t @ Lc.T
                log_q = (torch.lgamma(torch.tensor((dof + n) / 2, dtype=D)) - torch.lgamma(torch.tensor(dof / 2, dtype=D))
                         - 0.5 * n * math.log(dof * math.pi) - torch.log(torch.diagonal(Lc)).sum()
                         - 0.5 * (dof + n) * torch.log1p((t * t).sum(-1) / dof))
                zz = torch.linalg.solve_triangular(st.L, fs.T, upper=False).T
                log_prior = -0.5 * (zz * zz).sum(-1) - 0.5 * n * math.log(2 * math.pi) - torch.log(torch.diagonal(st.L)).sum()
                lws.append(log_prior + log_likelihood(fs, m.feedback, m.likelihood.ordinal, m.likelihood.preference) - log_q)
            lw = torch.cat(lws)
            _, k, ess = pareto_smoothed_weights(lw)
            cells.append(f"{(torch.logsumexp(lw, 0) - math.log(lw.numel())).item():.2f} ({k:.2f}, {ess:.0f})")
        print(f"| {l} | {lap:.2f} | {ep:.2f} | {cells[0]} | {cells[1]} |", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true")
    parser.add_argument("--scan", nargs="*", default=[])
    parser.add_argument("--importance", nargs="*", default=[])
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.check:
        check()
    scan(args.scan)
    for spec in args.importance:
        importance(spec)


if __name__ == "__main__":
    main()
