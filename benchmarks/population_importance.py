"""Pooled importances separate what everyone shares from what is personal (docs/population.md).

Simulated populations on the paper's 3-D grid (``paper-3d``'s space, evaluation actions, label
scale and link; :class:`~roial_torch.simulation.population.SimulatedPopulation`) whose shared
landscape depends on the first parameter only (ARD lengthscales ``(0.2, 1000, 1000)``) and whose
personal deviations depend on the second only (``(1000, 0.2, 1000)``); the third matters to
nobody. Six participants run 40 trials each with today's default loop (``ROIAL(space)``),
:meth:`Population.fit <roial_torch.population.Population.fit>` learns from their 240 answers, and
:func:`~roial_torch.analysis.pooled_sobol_indices` gives the total Sobol index of each parameter
in the shared landscape and in each participant's deviation, posterior median and 90% interval
of 256 joint posterior samples of each component (Saltelli/Jansen on 819 base points: one joint
sample of 4,095 actions). "Separated": the shared landscape's interval for the first parameter
lies above its interval for the second; a deviation's interval for the second above its
interval for the first.

Results are appended to ``--out`` as JSON lines (one per population), so a run resumes; ``--report``
prints the table.

Run::

    python benchmarks/population_importance.py --populations 4 --out benchmarks/results/population_importance.jsonl
    python benchmarks/population_importance.py --out benchmarks/results/population_importance.jsonl --report
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import torch

SHARES = (0.5, 0.7)
EARLIER, TRIALS = 6, 40
SHARED, PERSONAL = (0.2, 1000.0, 1000.0), (1000.0, 0.2, 1000.0)


def _read(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def simulated(population: int):
    from roial_torch.simulation.population import SimulatedPopulation

    return SimulatedPopulation(share=SHARES[population % len(SHARES)], seed=2000 + population,
                               shared_lengthscale=SHARED, personal_lengthscale=PERSONAL)


def run_population(p: int) -> dict[str, Any]:
    from roial_torch.analysis import pooled_sobol_indices
    from roial_torch.loop import ROIAL
    from roial_torch.loop.seeds import derived_seed
    from roial_torch.population import Population
    from roial_torch.simulation.runner import run_trials

    sim = simulated(p)
    loops = []
    for k in range(EARLIER):
        loop = ROIAL(sim.space, seed=derived_seed(p, "importance", k))
        for _ in run_trials(loop, sim.user(k), TRIALS):
            pass
        loops.append(loop)
    start = time.perf_counter()
    population = Population.fit(loops, names=[f"participant {k}" for k in range(EARLIER)], progress=False)
    fit_seconds = time.perf_counter() - start
    start = time.perf_counter()
    pooled = pooled_sobol_indices(population, num_samples=256, seed=p)
    seconds = time.perf_counter() - start
    return {"population": p, "share": sim.share, "learned_shares": population.shares.tolist(),
            "lengthscales": population.lengthscales(), "rows": pooled.rows(0.9), "fit_seconds": fit_seconds,
            "analysis_seconds": seconds}


def _interval(rows, component, parameter):
    r = next(r for r in rows if r["component"] == component and r["parameter"] == parameter)
    return r["value"], r["lower"], r["upper"]


def report(rows: list[dict[str, Any]]) -> None:
    print("| population | true share | mean learned share | shared: x1 | shared: x2 | shared: x3 | shared separated "
          "| deviations: x1, median (highest 95% end) | deviations: x2, median (lowest 5% end) | deviations: x3, "
          "median | deviations separated | lengthscales shared / personal | seconds (fit, analysis) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in sorted(rows, key=lambda r: r["population"]):
        names = sorted({x["parameter"] for x in r["rows"]}, key=[x["parameter"] for x in r["rows"]].index)
        shared = [_interval(r["rows"], "shared", n) for n in names]
        people = sorted({x["component"] for x in r["rows"]} - {"shared"})
        devs = [[_interval(r["rows"], c, n) for n in names] for c in people]
        separated = sum(d[1][1] > d[0][2] for d in devs)
        med = lambda j: sorted(d[j][0] for d in devs)[len(devs) // 2]  # noqa: E731
        fmt = lambda v: f"{v[0]:.3f} [{v[1]:.3f}, {v[2]:.3f}]"  # noqa: E731
        ls = r["lengthscales"]
        print(f"| {r['population']} | {r['share']} | {sum(r['learned_shares']) / len(r['learned_shares']):.2f} | "
              + " | ".join(fmt(v) for v in shared)
              + f" | {'yes' if shared[0][1] > shared[1][2] else 'no'} | "
              + f"{med(0):.3f} ({max(d[0][2] for d in devs):.3f}) | {med(1):.3f} ({min(d[1][1] for d in devs):.3f}) | "
              + f"{med(2):.3f} | {separated} of {len(devs)} | "
              + f"{', '.join(f'{v:.2g}' for v in ls['shared'])} / {', '.join(f'{v:.2g}' for v in ls['personal'])} | "
              + f"{r['fit_seconds']:.0f}, {r['analysis_seconds']:.0f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--populations", type=int, default=4)
    parser.add_argument("--out", default="benchmarks/results/population_importance.jsonl")
    parser.add_argument("--report", action="store_true")
    args = parser.parse_args()
    out = Path(args.out)
    if args.report:
        report(_read(out))
        return
    torch.set_num_threads(1)
    for p in range(args.populations):
        if any(r["population"] == p for r in _read(out)):
            continue
        row = run_population(p)
        out.parent.mkdir(parents=True, exist_ok=True)
        with out.open("a") as f:
            f.write(json.dumps(row) + "\n")
        print(f"population {p}: fit {row['fit_seconds']:.0f} s, analysis {row['analysis_seconds']:.0f} s", flush=True)
    report(_read(out))


if __name__ == "__main__":
    main()
