"""``roial simulate``, ``roial sweep`` and ``roial figures``: what they print and their help."""

from __future__ import annotations

import argparse
import json

import pytest

from roial_torch.cli import build_parser, main
from roial_torch.presets import PAPER_SIMULATION


def test_simulate_says_which_preset_and_acquisition_it_uses(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--trials", "2", "--grid", "5", "--quiet", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "acquisition roial with preset paper-simulation" in cap.err
    assert "Acquisition: roial, 2 trials" in cap.out
    assert f"Preset: paper-simulation ({PAPER_SIMULATION.description})" in cap.out
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["preset"], summary["acquisition"]) == ("paper-simulation", "roial")
    assert summary["preset_description"] == PAPER_SIMULATION.description
    assert main(["simulate", "--trials", "2", "--grid", "5", "--quiet", "--out", str(out), "--preset", "roial",
                 "--acquisition", "random"]) == 0
    assert "Preset: roial (" in capsys.readouterr().out


def test_simulate_lists_every_acquisition_and_runs_the_presets_own(tmp_path, capsys):
    from roial_torch.presets import DEFAULT
    from roial_torch.vocabulary import ACQUISITION_NAMES

    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    (option,) = [a for a in sub.choices["simulate"]._actions if a.dest == "acquisition"]
    assert all(name in option.help for name in ACQUISITION_NAMES) and "roi-variance for roial" in option.help
    out = tmp_path / "sim"
    assert main(["simulate", "--trials", "2", "--grid", "5", "--quiet", "--out", str(out), "--preset", "roial"]) == 0
    assert f"acquisition {DEFAULT.acquisition} with preset roial" in capsys.readouterr().err
    assert json.loads((out / "summary.json").read_text())["acquisition"] == DEFAULT.acquisition == "roi-variance"


@pytest.mark.parametrize("command", ["simulate", "sweep", "figures"])
def test_every_option_has_help(command):
    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    actions = [a for a in sub.choices[command]._actions if not isinstance(a, argparse._HelpAction)]
    assert actions and [a.dest for a in actions if not a.help] == []
