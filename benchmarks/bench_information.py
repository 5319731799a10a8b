"""Timing and accuracy of ``ordinal_preference_information`` (float64, CPU).

Run: ``python benchmarks/bench_information.py``
"""

from __future__ import annotations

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


def main(repeats=7):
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


if __name__ == "__main__":
    main()
