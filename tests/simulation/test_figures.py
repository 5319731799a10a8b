import math

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from roial_torch.simulation.figures import (
    conditions,
    draw_figures,
    paired_differences,
    plot_confusion_grid,
    plot_curves,
    summary_markdown,
    summary_table,
)
from roial_torch.simulation.runner import COLUMNS


def table() -> pd.DataFrame:
    """Two lambdas x 3 functions x checkpoints 0 and 80, with hand-chosen values."""
    rows = []
    visits = {-0.45: [2, 4, 6], math.inf: [5, 4, 9]}  # at 80 trials, per function
    errors = {-0.45: [0.30, 0.40, 0.50], math.inf: [0.35, 0.40, 0.60]}
    for lam in (-0.45, math.inf):
        for k in range(3):
            for trial in (0, 80):
                row = dict.fromkeys(COLUMNS, 0.0)
                row.update(benchmark="paper-3d", function=k, strategy="roial", acquisition="roial", roi_lambda=lam,
                           subset_size="500", ordinal_noise=0.1, preference_noise=0.02, seed=0, trial=trial)
                row["roa_visits"] = visits[lam][k] if trial else 0
                row["label_error"] = errors[lam][k] if trial else 1.0
                row["label_error_roi"] = row["preference_error"] = row["preference_error_roi"] = row["label_error"]
                row["roi_accuracy"] = 0.9
                row["seconds_per_trial"] = 0.05 if trial else math.nan
                row["confusion_00"], row["confusion_01"], row["confusion_11"] = 10 + k, 5, 85 - k
                rows.append(row)
    return pd.DataFrame(rows, columns=list(COLUMNS))


def test_conditions_label_the_varying_settings():
    cols, labels = conditions(table())
    assert cols == ["roi_lambda"] and list(dict.fromkeys(labels)) == ["λ=-0.45", "λ=none"]


def test_summary_statistics_by_hand():
    s = summary_table(table(), at=[80]).set_index("condition")
    assert s.loc["λ=-0.45", "n"] == 3
    assert s.loc["λ=-0.45", "roa_visits"] == pytest.approx(4.0)
    assert s.loc["λ=-0.45", "roa_visits_se"] == pytest.approx(2 / math.sqrt(3))  # sd of 2, 4, 6 is 2
    assert s.loc["λ=none", "label_error"] == pytest.approx(0.45)
    d = paired_differences(table(), at=[80], reference="λ=none").iloc[0]
    # visits -0.45 minus none per function: -3, 0, -3; errors: -0.05, 0, -0.10
    assert d["condition"] == "λ=-0.45" and d["n"] == 3
    assert d["roa_visits_diff"] == pytest.approx(-2.0)
    assert d["roa_visits_se"] == pytest.approx(np.std([-3, 0, -3], ddof=1) / math.sqrt(3))
    assert d["roa_visits_lower"] == pytest.approx(2 / 3) and d["roa_visits_higher"] == 0.0
    assert d["label_error_diff"] == pytest.approx(-0.05)
    md = summary_markdown(table(), at=[80], reference="λ=none")
    assert "| 80 | λ=-0.45 | 3 | 4.0 ± 1.2 | 0.400 ± 0.058 |" in md
    assert "| 80 | λ=-0.45 | 3 | -2.00 ± 1.00 [0.67 \\| 0.00] |" in md
    with pytest.raises(ValueError, match="no checkpoint at trial"):
        summary_table(table(), at=[40])


def test_curves_and_confusion_figures_draw_the_numbers(tmp_path):
    fig = plot_curves(table(), metrics=["roa_visits", "label_error"])
    ax = fig.axes[0]
    (line,) = [a for a in ax.get_children() if getattr(a, "get_gid", lambda: None)() == "mean_λ=-0.45"]
    np.testing.assert_allclose(line.get_xdata(), [0, 80])
    np.testing.assert_allclose(line.get_ydata(), [0, 4.0])
    plt.close(fig)
    fig = plot_confusion_grid(table(), at=[80])
    im = [a for a in fig.axes[0].get_children() if getattr(a, "get_gid", lambda: None)() == "confusion"][0]
    M = np.asarray(im.get_array())
    # summed over the 3 functions: C[0,0] = 33, C[0,1] = 15, C[1,1] = 252; column-normalised
    assert M[0, 0] == pytest.approx(1.0) and M[0, 1] == pytest.approx(15 / 267) and M[1, 1] == pytest.approx(252 / 267)
    plt.close(fig)
    files = draw_figures(table(), tmp_path, formats=("png",), prefix="lam-")
    assert sorted(f.name for f in files) == ["lam-paper-3d-confusion.png", "lam-paper-3d-curves.png", "lam-summary.md"]
    with pytest.raises(ValueError, match="format"):
        draw_figures(table(), tmp_path, formats=("gif",))


def test_illustration_1d_panels():
    from roial_torch.simulation.figures import plot_illustration_1d

    fig = plot_illustration_1d(0, trials=(1, 3))
    assert [ax.get_title() for ax in fig.axes] == ["trial 1", "trial 3"]
    pts = [a for a in fig.axes[1].get_children() if getattr(a, "get_gid", lambda: None)() == "datapoints"][0]
    assert len(pts.get_xdata()) == 3  # three distinct actions queried
    plt.close(fig)
