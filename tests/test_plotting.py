"""Numbers drawn by roial_torch.plotting equal the model's, computed independently."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pytest
import torch

from roial_torch.loop import ROIAL, ValidationReport
from roial_torch.models import OrdinalPreferenceGP
from roial_torch.plotting import (
    landscape_values,
    plot_confusion_matrix,
    plot_landscape_2d,
    plot_learning_curves,
    plot_ordinal_likelihood,
    plot_pair_landscapes,
    plot_posterior_1d,
    plot_posterior_strip,
    roi_block,
)
from roial_torch.simulation import GPPriorLandscape, SimulatedUser
from roial_torch.spaces import GridSpace, Parameter


@pytest.fixture(autouse=True)
def _close_figures():
    torch.set_num_threads(1)
    yield
    plt.close("all")


def by_gid(ax, gid):
    artists = [a for a in [*ax.lines, *ax.collections, *ax.patches, *ax.images] if a.get_gid() == gid]
    return artists


def model_1d():
    X = torch.tensor([[0.1], [0.4], [0.7], [0.9]], dtype=torch.float64)
    return OrdinalPreferenceGP(X, ordinal_indices=[0, 1, 2, 3], ordinal_labels=[0, 2, 4, 3], comparisons=[[2, 1], [1, 0]])


def band_bounds(band, x):
    """Lower and upper curves of a fill_between PolyCollection at the points x."""
    v = band.get_paths()[0].vertices
    n = len(x)
    # fill_between's closed path: (x0, y2[0]), then y1 forwards, then y2 backwards, then closing points.
    lower = np.interp(x, v[1 : n + 1, 0], v[1 : n + 1, 1])
    back = v[n + 2 : 2 * n + 2]
    upper = np.interp(x, back[::-1, 0], back[::-1, 1])
    return lower, upper


def test_posterior_1d_mean_band_threshold_and_datapoints():
    model = model_1d()
    X = torch.linspace(0, 1, 41, dtype=torch.float64).unsqueeze(-1)
    ax = plot_posterior_1d(model, X, roi_lambda=-0.45, true_utility=lambda x: x[:, 0] * 0.5)
    mean, var = model.predict(X)
    (line,) = by_gid(ax, "posterior_mean")
    np.testing.assert_allclose(line.get_xdata(), X[:, 0].numpy())
    np.testing.assert_allclose(line.get_ydata(), mean.detach().numpy(), rtol=1e-12, atol=1e-12)
    (band,) = by_gid(ax, "credible_band")
    lo, hi = band_bounds(band, X[:, 0].numpy())
    sd = var.detach().sqrt().numpy()
    np.testing.assert_allclose(lo, mean.detach().numpy() - 0.45 * sd, atol=1e-10)
    np.testing.assert_allclose(hi, mean.detach().numpy() + 0.45 * sd, atol=1e-10)
    (thr,) = by_gid(ax, "threshold")
    assert thr.get_ydata()[0] == pytest.approx(float(model.ordinal_likelihood.thresholds.detach()[0]))
    (pts,) = by_gid(ax, "datapoints")
    assert pts.get_marker() == "x"
    np.testing.assert_allclose(pts.get_xdata(), model.datapoints[:, 0].numpy())
    np.testing.assert_allclose(pts.get_ydata(), model.utility.detach().numpy(), atol=1e-12)
    (true,) = by_gid(ax, "true_utility")
    np.testing.assert_allclose(true.get_ydata(), 0.5 * X[:, 0].numpy())
    assert len(by_gid(ax, "roi")) == 1


def test_posterior_1d_default_band_is_two_std_and_loop_units():
    space = GridSpace([Parameter("speed", 1.0, 3.0, num_values=21, units="m/s")])
    loop = ROIAL(space, roi_lambda=None, seed=0)
    for a, y in ((1.2, 0), (2.0, 3), (2.8, 4)):
        loop.observe([a], ordinal=y, preference=None)
    X = space.candidates()
    ax = plot_posterior_1d(loop, X)
    mean, var = loop.predict(X)
    (line,) = by_gid(ax, "posterior_mean")
    np.testing.assert_allclose(line.get_ydata(), mean.numpy(), atol=1e-12)
    lo, hi = band_bounds(by_gid(ax, "credible_band")[0], X[:, 0].numpy())
    np.testing.assert_allclose(hi - lo, 4 * var.sqrt().numpy(), atol=1e-10)
    np.testing.assert_allclose(by_gid(ax, "datapoints")[0].get_xdata(), [1.2, 2.0, 2.8], atol=1e-12)
    assert ax.get_xlabel() == "speed (m/s)"
    assert not by_gid(ax, "roi")


def grid_loop():
    space = GridSpace(
        [
            Parameter("length", 0.1, 0.2, num_values=5, units="m"),
            Parameter("duration", 0.8, 1.2, num_values=4, units="s"),
            Parameter("roll", 5.0, 9.0, num_values=3, units="deg"),
        ]
    )
    loop = ROIAL(space, seed=1, roi_lambda=0.45)
    user = SimulatedUser(GPPriorLandscape(3, lengthscale=0.3, seed=2), space=space, seed=3)
    prev = None
    for _ in range(6):
        x = loop.suggest().as_tensor()
        loop.observe(x, ordinal=user.label(x), preference=None if prev is None else ("better" if user.prefer(x, prev) else "worse"))
        prev = x
    return space, loop, user


def test_landscape_2d_heatmap_equals_independent_average():
    space, loop, user = grid_loop()
    ax = plot_landscape_2d(loop, space, dims=(0, 2), quantity="mean")
    (mesh,) = by_gid(ax, "heatmap")
    Z = np.asarray(mesh.get_array()).reshape(3, 5)
    # Independent computation: the posterior over the 5 x 4 x 3 grid, mean over "duration".
    X = space.candidates()
    with torch.no_grad():
        mean, _ = loop.model.predict(space.normalize(X))
    expected = mean.reshape(5, 4, 3).mean(1).T.numpy()  # rows: roll, columns: length
    np.testing.assert_allclose(Z, expected, atol=1e-12)
    assert ax.get_xlabel() == "length (m)" and ax.get_ylabel() == "roll (deg)"
    (pts,) = by_gid(ax, "actions")
    acts = torch.tensor([t.action for t in loop.trials], dtype=torch.float64)
    np.testing.assert_allclose(pts.get_xdata(), acts[:, 0].numpy())
    np.testing.assert_allclose(pts.get_ydata(), acts[:, 2].numpy())


def test_landscape_2d_std_label_and_truth():
    space, loop, user = grid_loop()
    X = space.candidates()
    with torch.no_grad():
        _, var = loop.model.predict(space.normalize(X))
    ax = plot_landscape_2d(loop, quantity="std", colorbar=False)
    Z = np.asarray(by_gid(ax, "heatmap")[0].get_array()).reshape(4, 5)
    np.testing.assert_allclose(Z, var.sqrt().reshape(5, 4, 3).mean(2).T.numpy(), atol=1e-12)
    _, _, Zl = landscape_values(loop, space, quantity="label")
    np.testing.assert_allclose(Zl.numpy(), loop.predict_labels(X).double().reshape(5, 4, 3).mean(2).T.numpy())
    ax = plot_landscape_2d(user, space, quantity="label", colorbar=False)
    Zt = np.asarray(by_gid(ax, "heatmap")[0].get_array()).reshape(4, 5)
    np.testing.assert_allclose(Zt, user.true_label(X).double().reshape(5, 4, 3).mean(2).T.numpy())
    assert not by_gid(ax, "actions")
    # A bare model on the unit cube: the same numbers as the loop.
    _, _, Zm = landscape_values(loop.model, space, quantity="mean")
    _, _, Zloop = landscape_values(loop, space, quantity="mean")
    np.testing.assert_allclose(Zm.numpy(), Zloop.numpy(), atol=1e-12)
    with pytest.raises(ValueError, match="std"):
        landscape_values(user, space, quantity="std")


def test_confusion_matrix_column_normalisation_and_roi_block():
    C = torch.tensor([[3, 1, 0, 0], [1, 2, 1, 0], [0, 1, 4, 0], [0, 0, 2, 0]])
    report = ValidationReport(C, 0.5, 0.9, 0.6, 15, category_names=("very bad", "bad", "ok", "good"))
    ax = plot_confusion_matrix(report)
    (im,) = by_gid(ax, "confusion")
    M = np.asarray(im.get_array())
    sums = M.sum(0)
    np.testing.assert_allclose(sums[:3], 1.0)
    assert np.isnan(M[:, 3]).all()  # nothing predicted "good": an empty column stays blank
    np.testing.assert_allclose(M[:, 0], [0.75, 0.25, 0.0, 0.0])
    rects = by_gid(ax, "roi_block")
    assert len(rects) == 2
    assert {(r.get_xy(), r.get_width()) for r in rects} == {((-0.5, -0.5), 1), ((0.5, 0.5), 3)}
    assert [t.get_text() for t in ax.get_xticklabels()] == ["very bad", "bad", "ok", "good"]
    np.testing.assert_array_equal(roi_block(C), [[3, 1], [1, 10]])
    assert "0.87" in ax.get_title()  # (3 + 10) / 15
    counts = np.asarray(by_gid(plot_confusion_matrix(C.numpy(), normalize=None), "confusion")[0].get_array())
    np.testing.assert_array_equal(counts, C.numpy())


def test_learning_curves_mean_and_std():
    rng = np.random.default_rng(0)
    a, b = rng.random((3, 5)), rng.random((2, 5))
    ax = plot_learning_curves({"ROIAL": a, "random": b}, trials=[10, 20, 30, 40, 50])
    (line,) = by_gid(ax, "mean_ROIAL")
    np.testing.assert_allclose(line.get_xdata(), [10, 20, 30, 40, 50])
    np.testing.assert_allclose(line.get_ydata(), a.mean(0))
    lo, hi = band_bounds(by_gid(ax, "std_random")[0], np.array([10, 20, 30, 40, 50.0]))
    np.testing.assert_allclose(hi - lo, 2 * b.std(0), atol=1e-12)
    with pytest.raises(ValueError, match="columns"):
        plot_learning_curves({"x": a}, trials=[1, 2])


def test_learning_curves_standard_error_band():
    E = np.array([[1.0, 2.0], [3.0, 2.0], [5.0, 8.0]])
    ax = plot_learning_curves({"m": E}, band="sem", count_label="units")
    lo, hi = band_bounds(by_gid(ax, "sem_m")[0], np.array([1.0, 2.0]))
    # column 1: values 1, 3, 5 (sd 2, se 2/sqrt 3); column 2: 2, 2, 8 (sd sqrt 12, se 2)
    np.testing.assert_allclose((hi - lo) / 2, [2 / np.sqrt(3), 2.0], atol=1e-12)
    assert "m (3 units)" in [t.get_text() for t in ax.get_legend().get_texts()]
    with pytest.raises(ValueError, match="band"):
        plot_learning_curves({"m": E}, band="iqr")


def test_ordinal_likelihood_curves_sum_to_one():
    model = model_1d()
    f = torch.linspace(-1.5, 1.5, 31, dtype=torch.float64)
    _, ax = plt.subplots()
    assert plot_ordinal_likelihood(model, f, ax=ax) is ax
    P = np.stack([by_gid(ax, f"category_{k}")[0].get_ydata() for k in range(5)])
    np.testing.assert_allclose(P.sum(0), 1.0, atol=1e-12)
    np.testing.assert_allclose(P, model.ordinal_likelihood.log_probs(f).exp().detach().numpy().T, atol=1e-12)
    assert len(by_gid(ax, "threshold")) == 4


def test_learning_curves_ignore_nan_entries():
    E = np.array([[1.0, 2.0, np.nan], [3.0, np.nan, np.nan]])
    ax = plot_learning_curves({"m": E})
    y = by_gid(ax, "mean_m")[0].get_ydata()
    np.testing.assert_allclose(y[:2], [2.0, 2.0])
    assert np.isnan(y[2])


def test_import_does_not_load_pyplot():
    import subprocess
    import sys

    code = "import sys, roial_torch.plotting; print('matplotlib.pyplot' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_pair_landscapes_every_pair_and_rows_per_participant():
    space, loop, user = grid_loop()
    fig = plot_pair_landscapes([loop, user], titles=["model", "truth"])
    axes = np.asarray(fig.axes[:6]).reshape(2, 3)
    assert [a.get_gid() for a in axes[0]] == ["pair_0_1", "pair_0_2", "pair_1_2"]
    for row, src in enumerate((loop, user)):
        for col, dims in enumerate(((0, 1), (0, 2), (1, 2))):
            (mesh,) = by_gid(axes[row, col], "heatmap")
            _, _, Z = landscape_values(src, space, dims=dims)
            np.testing.assert_allclose(np.asarray(mesh.get_array()).reshape(Z.shape), Z.numpy(), atol=1e-12)
    # one shared colour scale
    limits = {by_gid(a, "heatmap")[0].get_clim() for a in axes.ravel()}
    assert len(limits) == 1
    with pytest.raises(ValueError, match="at least 2 parameters"):
        plot_pair_landscapes(ROIAL(GridSpace([Parameter("a", 0, 1, num_values=3)])))


def test_posterior_strip_one_panel_per_snapshot_in_user_units():
    space = GridSpace([Parameter("speed", 1.0, 3.0, num_values=41, units="m/s")])
    loop = ROIAL(space, roi_lambda=-0.45, seed=0)
    snapshots = []
    for k, (a, y) in enumerate(((1.2, 0), (2.0, 3), (2.8, 4), (1.6, 2))):
        loop.observe([a], ordinal=y, preference=None if k == 0 else "better")
        if k in (0, 2, 3):
            snapshots.append(loop.model)
    X = space.candidates()
    fig = plot_posterior_strip(snapshots, X, space=space, roi_lambda=-0.45)
    assert len(fig.axes) == 3 and [a.get_title() for a in fig.axes] == ["1 datapoint", "3 datapoints", "4 datapoints"]
    for ax, m in zip(fig.axes, snapshots):
        (line,) = by_gid(ax, "posterior_mean")
        with torch.no_grad():
            mean, _ = m.predict(space.normalize(X))
        np.testing.assert_allclose(line.get_ydata(), mean.numpy(), atol=1e-12)
        assert len(by_gid(ax, "roi")) == 1
    assert len({a.get_ylim() for a in fig.axes}) == 1


def two_d_loop():
    space = GridSpace([Parameter("length", 0.1, 0.2, num_values=6, units="m"),
                       Parameter("roll", 5.0, 9.0, num_values=5, units="deg")])
    names = ("very bad", "bad", "ok", "good")
    loop = ROIAL(space, thresholds=(-0.5, 0.0, 0.5), category_names=names, seed=0)
    user = SimulatedUser(GPPriorLandscape(2, lengthscale=0.3, seed=4), num_categories=4, thresholds=(-0.5, 0.0, 0.5),
                         space=space, seed=4)
    prev = None
    for _ in range(6):
        x = loop.suggest().as_tensor()
        preference = None if prev is None else ("better" if user.prefer(x, prev) else "worse")
        loop.observe(x, ordinal=user.label(x), preference=preference)
        prev = x
    return space, loop, user, names


def test_label_landscape_has_a_discrete_colorbar_with_the_category_names():
    from matplotlib.colors import BoundaryNorm

    space, loop, user, names = two_d_loop()
    ax = plot_landscape_2d(loop, quantity="label")
    (mesh,) = by_gid(ax, "heatmap")
    # one colour per category, boundaries half-way between the categories
    assert isinstance(mesh.norm, BoundaryNorm) and mesh.cmap.N == 4
    np.testing.assert_allclose(mesh.norm.boundaries, [-0.5, 0.5, 1.5, 2.5, 3.5])
    cbar = mesh.colorbar
    np.testing.assert_allclose(cbar.get_ticks(), [0, 1, 2, 3])  # the band centres
    assert [t.get_text() for t in cbar.ax.get_yticklabels()] == list(names)
    assert cbar.ax.get_ylabel() == "label"
    # each category is drawn in its own colour: the colour of a cell is the colour of its label
    Z = np.asarray(mesh.get_array()).reshape(5, 6)
    np.testing.assert_array_equal(Z, loop.predict_labels(space.candidates()).reshape(6, 5).T.numpy())
    colours = mesh.cmap(mesh.norm(Z))
    for k in range(4):
        cells = colours[Z == k]
        if len(cells):
            np.testing.assert_allclose(cells, np.repeat([mesh.cmap(k)], len(cells), 0))
    assert len({tuple(mesh.cmap(mesh.norm(k))) for k in range(4)}) == 4
    # the truth (a SimulatedUser has no names): names given, the same scale
    ax = plot_landscape_2d(user, space, quantity="label", category_names=names)
    truth = by_gid(ax, "heatmap")[0]
    assert truth.cmap.N == 4 and [t.get_text() for t in truth.colorbar.ax.get_yticklabels()] == list(names)
    assert [t.get_text() for t in plot_landscape_2d(user, space, quantity="label").collections[0]
            .colorbar.ax.get_yticklabels()] == ["0", "1", "2", "3"]
    with pytest.raises(ValueError, match="4 categories, but 2"):
        plot_landscape_2d(loop, quantity="label", category_names=("a", "b"))


def test_averaged_labels_keep_a_continuous_scale_with_category_ticks():
    from matplotlib.colors import BoundaryNorm

    space, loop, user = grid_loop()  # 3-D: each panel averages labels over a third parameter
    ax = plot_landscape_2d(loop, quantity="label")
    (mesh,) = by_gid(ax, "heatmap")
    assert not isinstance(mesh.norm, BoundaryNorm) and mesh.get_clim() == (0, 4)
    assert [t.get_text() for t in mesh.colorbar.ax.get_yticklabels()] == ["0", "1", "2", "3", "4"]
    assert mesh.colorbar.ax.get_ylabel() == "label (averaged)"
    # a 2-D space's pair panel is not averaged: discrete, shared by the rows
    space2, loop2, user2, names = two_d_loop()
    fig = plot_pair_landscapes([loop2, user2], quantity="label")
    meshes = [by_gid(a, "heatmap")[0] for a in fig.axes[:2]]
    assert all(isinstance(m.norm, BoundaryNorm) and m.cmap.N == 4 for m in meshes)
    assert [t.get_text() for t in meshes[0].colorbar.ax.get_yticklabels()] == list(names)


def test_legends_off_the_data():
    space = GridSpace([Parameter("speed", 1.0, 3.0, num_values=41, units="m/s")])
    loop = ROIAL(space, roi_lambda=-0.45, seed=0)
    snapshots = []
    for k, (a, y) in enumerate(((1.2, 0), (2.0, 3), (2.8, 4))):
        loop.observe([a], ordinal=y, preference=None if k == 0 else "better")
        snapshots.append(loop.model)
    fig = plot_posterior_strip(snapshots, space.candidates(), space=space, roi_lambda=-0.45)
    assert all(a.get_legend() is None for a in fig.axes) and len(fig.legends) == 1
    fig.canvas.draw()
    legend_box = fig.legends[0].get_window_extent()
    for a in fig.axes:  # the figure legend overlaps no panel
        assert not legend_box.overlaps(a.get_window_extent())
    assert "posterior mean" in [t.get_text() for t in fig.legends[0].get_texts()]
    # axes-level: "outside" puts the legend right of the axes, None draws none
    ax = plot_learning_curves({"a": np.ones((2, 3)), "b": np.zeros((2, 3))}, legend="outside")
    ax.figure.canvas.draw()
    assert ax.get_legend().get_window_extent().x0 >= ax.get_window_extent().x1
    assert plot_posterior_1d(loop, space.candidates(), legend=None).get_legend() is None
    with pytest.raises(ValueError, match="legend must be"):
        plot_learning_curves({"a": np.ones(3)}, legend="inside")


def test_confusion_matrix_title_keeps_the_agreement():
    C = torch.tensor([[3, 1, 0], [1, 2, 1], [0, 1, 4]])
    ax = plot_confusion_matrix(C, title="participant A")
    assert ax.get_title() == "participant A\nROA vs ROI agreement 0.85 (13 trials)"  # (3 + 8) / 13


def test_population_landscapes_put_the_shared_landscape_on_top_and_a_row_per_participant():
    from roial_torch.plotting import plot_population_landscapes, landscape_values
    from roial_torch.population import Population
    from roial_torch.simulation.runner import run_trials
    from roial_torch.spaces import unit_grid

    space = unit_grid(3, 4)
    loops = []
    for k in range(2):
        loop = ROIAL(space, seed=k, hyperparameters="fixed")
        for _ in run_trials(loop, SimulatedUser(GPPriorLandscape(3, seed=k), space=space, seed=k), 5):
            pass
        loops.append(loop)
    population = Population.fit(loops, names=["a", "b"], progress=False, max_iterations=5)
    fig = plot_population_landscapes(population)
    axes = np.asarray(fig.axes[:9]).reshape(3, 3)  # 3 rows (shared, a, b) x 3 pairs, then the colour bar
    assert [a.get_gid() for a in axes[0]] == ["pair_0_1", "pair_0_2", "pair_1_2"]
    assert [a.get_title(loc="left") for a in axes[:, 0]] == ["population (shared)", "a", "b"]
    # the top row is the shared landscape's posterior mean, averaged over the third parameter
    mesh = next(c for c in axes[0, 0].collections if c.get_gid() == "heatmap")
    U = space.normalize(space.candidates()).double()
    mean, _ = population.model.shared_posterior(U)
    _, _, Z = landscape_values(lambda X: mean, space)  # the same actions, in order
    np.testing.assert_allclose(np.asarray(mesh.get_array()).reshape(Z.shape), Z.numpy(), atol=1e-12)
    # each participant's row shows their own tried actions only
    for row, loop in zip(axes[1:, 0], loops):
        pts = next(line for line in row.lines if line.get_gid() == "actions")
        assert len(pts.get_xdata()) == population.model.participants.eq(loops.index(loop)).sum()
    plt.close(fig)
    fig = plot_population_landscapes(population, what="deviation", quantity="std", participants=[1])
    assert [a.get_title(loc="left") for a in fig.axes[:6:3]] == ["population (shared)", "b (deviation)"]
    plt.close(fig)
    with pytest.raises(ValueError, match="no labels"):
        plot_population_landscapes(population, quantity="label")
    with pytest.raises(ValueError, match="no participant named"):
        plot_population_landscapes(population, participants=["z"])
