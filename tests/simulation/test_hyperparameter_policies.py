"""Hyperparameter policies in simulated studies, sweep files and ``roial simulate``."""

from __future__ import annotations

import json

import pytest
import torch

from roial_torch.presets import HyperparameterPolicy
from roial_torch.simulation.runner import SimulatedStudy, function_truth, loop_for, run_study, run_trials, user_for
from roial_torch.simulation.benchmarks import get_benchmark
from roial_torch.simulation.sweep import Sweep

POLICY = HyperparameterPolicy(mode="posterior", every=6, start_after=6, num_samples=3)


def test_a_posterior_studys_label_error_is_the_mixtures():
    study = SimulatedStudy(benchmark="illustration-1d", function=1, trials=12, checkpoints=(12,))
    study = study.with_settings(hyperparameters=POLICY)
    table = run_study(study)
    # the same loop by hand: the label error of the mixture's predicted labels
    resolved = study.resolved()
    bench = get_benchmark(resolved.benchmark)
    truth = function_truth(bench, resolved.function, resolved.num_pairs)
    loop, user = loop_for(resolved, bench), user_for(resolved, bench)
    for _ in run_trials(loop, user, 12):
        pass
    assert type(loop.model).__name__ == "FullyBayesianOrdinalPreferenceGP"
    want = (loop.predict_labels(truth.X) - truth.labels).abs().double().mean().item()
    assert table["label_error"].iloc[0] == pytest.approx(want)
    fixed = run_study(SimulatedStudy(benchmark="illustration-1d", function=1, trials=12, checkpoints=(12,)))
    assert fixed["roa_visits"].iloc[0] == table["roa_visits"].iloc[0]  # the queries did not change


def test_a_sweep_strategy_takes_a_policy_by_name_or_table_and_keeps_old_keys():
    base = {"benchmark": "illustration-1d", "functions": 1, "trials": 4, "checkpoints": [4],
            "strategies": {"fixed": {"acquisition": "roial"}}}
    old = Sweep.from_dict(base)
    named = Sweep.from_dict({**base, "strategies": {"fixed": {"acquisition": "roial", "hyperparameters": "fixed"}}})
    assert [c.key for c in named.studies()] == [c.key for c in old.studies()]  # "fixed" is the old default
    post = Sweep.from_dict({**base, "strategies": {"p": {"acquisition": "roial", "hyperparameters": "posterior"}}})
    (cell,) = post.studies()
    assert cell.preset.policy.mode == "posterior" and cell.key != old.studies()[0].key
    table = Sweep.from_dict({**base, "strategies": {"p": {"hyperparameters": {"mode": "map", "every": 2}}}})
    assert table.studies()[0].preset.policy.every == 2
    with pytest.raises(ValueError, match="hyperparameters"):
        Sweep.from_dict({**base, "strategies": {"p": {"hyperparameters": "maximum"}}})
    with pytest.raises(ValueError, match="not both"):
        Sweep.from_dict({**base, "strategies": {"p": {"refit_every": 2, "hyperparameters": "map"}}})


def test_roial_simulate_takes_hyperparameters(tmp_path, capsys):
    from roial_torch.cli import main

    out = tmp_path / "sim"
    code = main(["simulate", "--dim", "1", "--grid", "40", "--trials", "12", "--hyperparameters", "map",
                 "--quiet", "--out", str(out)])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["hyperparameters"]["policy"] == "map" and summary["hyperparameters"]["refreshes"] == 1
    assert "Hyperparameters: map" in capsys.readouterr().out
    assert main(["simulate", "--dim", "1", "--grid", "40", "--trials", "2", "--hyperparameters", "best",
                 "--quiet", "--out", str(out)]) != 0
