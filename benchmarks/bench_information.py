"""Timing and accuracy of ``ordinal_preference_information`` (float64, CPU).

Run: ``python benchmarks/bench_information.py``
"""

from __future__ import annotations

import argparse
import importlib.util
import pathlib
import statistics
import time

import torch

from roial_torch.acquisition.information import ordinal_preference_information

DT = torch.float64
B5 = torch.cumsum(torch.tensor([-0.5, 0.4, 0.4, 0.4], dtype=DT), 0)
CO, CP = torch.tensor(0.1, dtype=DT), torch.tensor(0.02, dtype=DT)


def posteriors(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    sd = 0.05 + 0.95 * torch.rand(n, 2, generator=g, dtype=DT)
    rho = 1.8 * torch.rand(n, generator=g, dtype=DT) - 0.9
    mean = -1.5 + 3 * torch.rand(n, 2, generator=g, dtype=DT)
    off = rho * sd[:, 0] * sd[:, 1]
    cov = torch.stack([torch.stack([sd[:, 0] ** 2, off], -1), torch.stack([off, sd[:, 1] ** 2], -1)], -2)
    return mean, cov


def acquisition_table(repeats=7):
    """The whole acquisition on a model with 80 datapoints: posterior + numerics (+ ROI)."""
    from roial_torch.acquisition import ROIInformationGain
    from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
    from roial_torch.models import OrdinalPreferenceGP

    g = torch.Generator().manual_seed(0)
    n = 80
    X = torch.rand(n, 3, generator=g, dtype=torch.float64)
    f = torch.sin(4 * X[:, 0]) + X[:, 1] - X[:, 2]
    labels = torch.bucketize(f, B5)
    comps = torch.stack([torch.arange(1, n), torch.arange(0, n - 1)], -1)
    comps = torch.where((f[comps[:, 0]] >= f[comps[:, 1]]).unsqueeze(-1), comps, comps.flip(-1))
    model = OrdinalPreferenceGP(
        X, torch.arange(n), labels, comps,
        ordinal_likelihood=OrdinalLikelihood(B5, CO), preference_likelihood=PreferenceLikelihood(CP),
        utility_noise=0.01,
    )
    model.covar_module.base_kernel.lengthscale = torch.full((1, 3), 0.15, dtype=torch.float64)
    model.utility
    print(f"\nwhole acquisition, model with {n} datapoints (3-D), previous action given, float64:")
    print(f"{'candidates':>10} | {'forward (all values)':>20} | {'maximize, lambda=-0.45':>22} | {'in ROI':>6}")
    for N in (500, 8000, 40000):
        C = torch.rand(N, 3, generator=g, dtype=torch.float64)
        acq = ROIInformationGain(model, X[-1:], roi_lambda=-0.45)
        free = ROIInformationGain(model, X[-1:])
        times = {}
        with torch.no_grad():
            for name, fn in (("forward", lambda: free(C.unsqueeze(-2))), ("maximize", lambda: acq.discrete_argmax(C))):
                fn()
                ts = []
                for _ in range(repeats):
                    t = time.perf_counter()
                    out = fn()
                    ts.append(time.perf_counter() - t)
                times[name] = statistics.median(ts) * 1e3
                if name == "maximize":
                    inside = out[2]
        print(f"{N:>10} | {times['forward']:>17.1f} ms | {times['maximize']:>19.1f} ms | {inside:>6}")
    print("goal: 8,000 candidates in under 50 ms")


def main(repeats=7):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print("torch threads:", torch.get_num_threads())
    print(f"{'candidates':>10} | {'ordinal only':>12} | {'preference only':>15} | {'both':>8}")
    for n in (500, 8000, 40000):
        mean, cov = posteriors(n)
        row = []
        for fb in (("ordinal",), ("preference",), ("ordinal", "preference")):
            ordinal_preference_information(mean, cov, B5, CO, CP, feedback=fb)
            ts = []
            for _ in range(repeats):
                t = time.perf_counter()
                ordinal_preference_information(mean, cov, B5, CO, CP, feedback=fb)
                ts.append(time.perf_counter() - t)
            row.append(statistics.median(ts) * 1e3)
        print(f"{n:>10} | {row[0]:>9.1f} ms | {row[1]:>12.1f} ms | {row[2]:>5.1f} ms")
    print("reference: about 0.6 s per trial for 500 candidates with 1000 MC samples per "
          "candidate in the paper's code")
    path = pathlib.Path(__file__).parents[1] / "tests" / "acquisition" / "test_information.py"
    spec = importlib.util.spec_from_file_location("_t", path)
    t = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(t)
    mean, cov = t._posteriors(24, seed=123)
    for link in ("logit", "probit"):
        ref, _, _ = t.monte_carlo(mean, cov, B5, 0.1, 0.02, link, link)
        got = ordinal_preference_information(
            mean, cov, B5, CO, CP, ordinal_link=link, preference_link=link
        )
        print(f"max |error| vs QMC (2^20 samples, 24 posteriors, {link}): "
              f"{(got - ref).abs().max().item():.2e} nats")
    acquisition_table(repeats)


if __name__ == "__main__":
    main()
