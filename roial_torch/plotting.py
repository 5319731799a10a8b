r"""Matplotlib views of a ROIAL model, loop, study and simulation (the paper's figures).

- :func:`plot_posterior_1d`: posterior mean, a credible band, the ROI and the threshold
  :math:`b_1` of a 1-D model, with the queried actions (the paper's Fig. 1).
- :func:`plot_landscape_2d`: a heatmap over two parameters of a finite action space,
  averaged over the other parameters (the paper's Fig. 4), with the sampled actions.
- :func:`plot_confusion_matrix`: reported versus predicted validation labels, with the
  region-of-avoidance block outlined (the paper's Fig. 6).
- :func:`plot_learning_curves`: an error against the trial number, mean and standard
  deviation over seeds, one curve per method (the paper's Figs. 3 and 5).
- :func:`plot_ordinal_likelihood`: :math:`P(y \mid f)` of every category against ``f``.
- :func:`plot_pair_landscapes`: every parameter-pair panel of a ``d``-D landscape, one row per
  participant (the paper's landscape figure); returns the Figure.
- :func:`plot_population_landscapes`: the same for a population: the landscape everyone shares
  on top, then one row per participant (their utility, or their own deviation); returns the
  Figure.
- :func:`plot_posterior_strip`: the 1-D posterior and ROI after successive trials (the paper's
  Fig. 1); returns the Figure.

Axes-level functions take an optional ``ax=`` (a new figure is made when it is ``None``) and
return the Axes they drew on (``ax.figure`` is the Figure), as matplotlib's own plotting
methods and seaborn's axes-level functions do; figure-level ones take ``fig=`` and return the
Figure. Matplotlib is imported inside the functions only, and
``pyplot`` only when a new figure is needed, so importing this module never touches a
display (headless sessions get matplotlib's non-interactive fallback backend).

Artists carry a ``gid`` (``artist.get_gid()``) saying what they show, so that tests and
scripts can find them: ``"posterior_mean"``, ``"credible_band"``, ``"roi"``,
``"threshold"``, ``"true_threshold"``, ``"true_utility"``, ``"datapoints"``, ``"heatmap"``,
``"actions"``, ``"confusion"``, ``"roi_block"``, ``"mean_<name>"``, ``"std_<name>"``,
``"category_<y>"``.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from roial_torch.checks import is_integer
from roial_torch.likelihoods.ordinal import noiseless_labels
from roial_torch.loop.validation import roi_block
from roial_torch.spaces import ActionSpace

__all__ = [
    "PosteriorView",
    "landscape_values",
    "posterior_view",
    "plot_confusion_matrix",
    "plot_landscape_2d",
    "plot_learning_curves",
    "plot_ordinal_likelihood",
    "plot_pair_landscapes",
    "plot_population_landscapes",
    "plot_posterior_1d",
    "plot_posterior_strip",
    "roi_block",
]

QUANTITIES = ("mean", "std", "label")
NORMALIZATIONS = ("column", "row", None)


def _new_axes(ax: Any = None) -> Any:
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    _, ax = plt.subplots()
    return ax


def _numpy(t: Any) -> np.ndarray:
    if torch.is_tensor(t):
        return t.detach().cpu().double().numpy()
    return np.asarray(t, dtype=float)


def _axis_label(space: ActionSpace | None, k: int, default: str) -> str:
    if space is None:
        return default
    name, units = space.names[k], space.units[k]
    return f"{name} ({units})" if units else name


LEGEND_PLACES = ("best", "outside", None)


def _legend(ax: Any, where: str | None) -> None:
    """``"best"``: matplotlib's choice inside the axes; ``"outside"``: to the right of the
    axes, clear of the data; ``None``: no legend."""
    if where not in LEGEND_PLACES:
        raise ValueError(f"legend must be 'best', 'outside' or None, got {where!r}.")
    if where == "best":
        ax.legend(loc="best", fontsize="small")
    elif where == "outside":
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize="small")


def _category_names(source: Any, r: int, names: Sequence[str] | None) -> list[str]:
    """``names`` if given, else the source's ``category_names``, else ``"0" .. "r-1"``."""
    if names is None:
        names = getattr(source, "category_names", None)
    names = [str(k) for k in range(r)] if names is None else [str(n) for n in names]
    if len(names) != r:
        raise ValueError(f"{r} categories, but {len(names)} category names.")
    return names


def _label_scale(r: int, cmap: Any, discrete: bool) -> tuple[Any, Any]:
    """The colour map and norm of a label heatmap with ``r`` categories.

    ``discrete``: one colour per category (``r`` colours of ``cmap``) and a
    :class:`~matplotlib.colors.BoundaryNorm` with boundaries at ``-0.5, 0.5, ..., r - 0.5``,
    so that each category is one band of the colour bar; otherwise the continuous map on
    ``[0, r - 1]`` (for labels averaged over other parameters, which are fractional).
    """
    import matplotlib
    from matplotlib.colors import BoundaryNorm, Normalize

    base = matplotlib.colormaps[cmap or "viridis"] if not hasattr(cmap, "resampled") else cmap
    if discrete:
        return base.resampled(r), BoundaryNorm(np.arange(r + 1) - 0.5, r)
    return base, Normalize(vmin=0, vmax=r - 1)


def _label_colorbar(colorbar: Any, names: Sequence[str]) -> None:
    """Ticks at the category values ``0 .. r-1`` (the band centres), labelled with the names."""
    colorbar.set_ticks(range(len(names)), labels=list(names))
    colorbar.minorticks_off()


def _integral(Z: Any) -> bool:
    z = _numpy(Z)
    z = z[np.isfinite(z)]
    return bool(z.size) and bool(np.all(z == np.round(z)))


# ---------------------------------------------------------------------- what the plots read
@dataclass(frozen=True)
class PosteriorView:
    r"""What the plots read of a posterior, in the coordinates the plot is drawn in.

    Made by :func:`posterior_view` from a loop or a model; build one directly to plot
    anything else with a Gaussian posterior over the utility.

    Attributes:
        predict: ``X -> (mean, variance)`` at ``N x d`` inputs (each ``N``).
        thresholds: The model's thresholds :math:`b_1 < \dots < b_{r-1}`.
        datapoints: ``n x d`` actions with feedback (or ``None``).
        utility: ``n`` MAP utilities at ``datapoints`` (or ``None``).
        roi_lambda: The ROI's :math:`\lambda` (``None``: no ROI).
        space: The action space the coordinates belong to (or ``None``).
        predict_labels: ``X -> labels``; default: the category of the posterior mean.
    """

    predict: Callable[[Tensor], tuple[Tensor, Tensor]]
    thresholds: Tensor
    datapoints: Tensor | None = None
    utility: Tensor | None = None
    roi_lambda: float | None = None
    space: ActionSpace | None = None
    predict_labels: Callable[[Tensor], Tensor] | None = None

    @property
    def num_categories(self) -> int:
        return int(self.thresholds.numel()) + 1

    def labels(self, X: Tensor) -> Tensor:
        """Predicted labels at ``X``."""
        if self.predict_labels is not None:
            return self.predict_labels(X)
        mean, _ = self.predict(X)
        return noiseless_labels(mean, self.thresholds)


def posterior_view(source: Any, space: ActionSpace | None = None, *, normalize: bool = True) -> PosteriorView:
    """The :class:`PosteriorView` of a ROIAL loop (user units) or a model.

    Args:
        source: A :class:`~roial_torch.loop.ROIAL` loop (anything with ``model``, ``space``,
            ``predict`` and ``predict_labels``), a model with ``predict`` and an
            ``ordinal_likelihood`` (such as :class:`~roial_torch.models.OrdinalPreferenceGP`), or
            a :class:`PosteriorView`.
        space: For a model: the space whose user units the plot uses, when the model lives on
            its unit cube (``normalize=True``, as ROIAL's does).
        normalize: For a model with a ``space``: whether it takes unit-cube inputs.

    Raises:
        TypeError: for anything else.
    """
    if isinstance(source, PosteriorView):
        return source
    if all(hasattr(source, a) for a in ("model", "space", "predict", "predict_labels", "thresholds")):
        gp, sp = source.model, source.space
        return PosteriorView(
            predict=source.predict, thresholds=source.thresholds, roi_lambda=getattr(source, "roi_lambda", None),
            datapoints=None if gp is None else sp.unnormalize(gp.datapoints),
            utility=None if gp is None else gp.utility.detach(), space=sp, predict_labels=source.predict_labels,
        )
    if hasattr(source, "predict") and hasattr(source, "ordinal_likelihood"):
        scaled = space is not None and normalize

        def predict(X: Tensor) -> tuple[Tensor, Tensor]:
            U = space.normalize(X) if scaled else X
            with torch.no_grad():
                return source.predict(U.to(source.datapoints))

        data = getattr(source, "datapoints", None)
        return PosteriorView(
            predict=predict, thresholds=source.ordinal_likelihood.thresholds.detach(),
            datapoints=None if data is None else (space.unnormalize(data) if scaled else data),
            utility=source.utility.detach() if data is not None else None, space=space,
        )
    raise TypeError(
        f"cannot read a posterior from a {type(source).__name__}: give a ROIAL loop, a model with predict and "
        "ordinal_likelihood, or a PosteriorView."
    )


# ---------------------------------------------------------------------- 1-D posterior
def plot_posterior_1d(
    model: Any,
    X: Tensor,
    *,
    roi_lambda: float | None = None,
    true_utility: Callable[[Tensor], Tensor] | Tensor | None = None,
    true_threshold: float | None = None,
    legend: str | None = "best",
    ax: Any = None,
) -> Any:
    r"""The posterior of a 1-D model as in the paper's Fig. 1.

    Draws the posterior mean :math:`\mu(x)`, a shaded band :math:`\mu \pm |\lambda|\sigma`
    (:math:`\mu \pm 2\sigma` when ``roi_lambda`` is ``None``), the model's first threshold
    :math:`b_1` as a dotted line, the queried actions as ``"x"`` markers at their MAP
    utilities, and, with ``roi_lambda``, the region of interest
    :math:`\mu + \lambda\sigma > b_1` as a light strip along the x axis.

    Args:
        model: A 1-D :class:`~roial_torch.models.OrdinalPreferenceGP` (``X`` in its input
            coordinates), a 1-D :class:`~roial_torch.loop.ROIAL` loop (``X`` in user
            units; its model lives on the unit cube), or a :class:`PosteriorView`.
        X: ``N x 1`` (or ``N``) inputs at which to draw the posterior.
        roi_lambda: The ROI's :math:`\lambda` (the band is then :math:`\pm|\lambda|\sigma`).
            For a loop, default: the loop's own ``roi_lambda``.
        true_utility: Optional true utility: a callable on ``N x 1`` inputs or ``N`` values.
        true_threshold: Optional true :math:`b_1`, drawn as a solid grey line.
        legend: ``"best"`` (inside the axes, where matplotlib finds room), ``"outside"`` (to
            the right of the axes, clear of the data) or ``None``.
        ax: Axes to draw on (default: a new figure).

    Returns:
        The Axes.
    """
    X = torch.as_tensor(X)
    if not X.is_floating_point():
        X = X.double()
    if X.dim() == 1:
        X = X.unsqueeze(-1)
    if X.dim() != 2 or X.shape[-1] != 1:
        raise ValueError(f"X must be N x 1 (a 1-D model), got shape {tuple(X.shape)}.")
    view = posterior_view(model)
    d = view.space.dim if view.space is not None else (None if view.datapoints is None else view.datapoints.shape[-1])
    if d not in (None, 1):
        raise ValueError(f"plot_posterior_1d needs a 1-D model or loop, got {d} parameters.")
    if roi_lambda is None:
        roi_lambda = view.roi_lambda
    mean, var = view.predict(X.to(torch.float64) if view.space is not None else X.to(view.thresholds))
    b1 = float(view.thresholds[0])
    xlabel = _axis_label(view.space, 0, "x")
    ax = _new_axes(ax)
    x = _numpy(X[:, 0])
    m = _numpy(mean)
    s = np.sqrt(np.clip(_numpy(var), 0.0, None))
    width = 2.0 if roi_lambda is None else abs(float(roi_lambda))
    band_label = r"$\mu \pm 2\sigma$" if roi_lambda is None else rf"$\mu \pm {width:g}\sigma$"
    band = ax.fill_between(x, m - width * s, m + width * s, color="C0", alpha=0.25, linewidth=0, label=band_label)
    band.set_gid("credible_band")
    (line,) = ax.plot(x, m, color="C0", label="posterior mean")
    line.set_gid("posterior_mean")
    thr = ax.axhline(b1, color="0.4", linestyle=":", label=r"model $b_1$")
    thr.set_gid("threshold")
    if true_threshold is not None:
        t = ax.axhline(float(true_threshold), color="0.4", linestyle="-", linewidth=1, label=r"true $b_1$")
        t.set_gid("true_threshold")
    if true_utility is not None:
        values = true_utility(X) if callable(true_utility) else true_utility
        (tl,) = ax.plot(x, _numpy(values).reshape(-1), color="C1", label="true utility")
        tl.set_gid("true_utility")
    if roi_lambda is not None:
        inside = m + float(roi_lambda) * s > b1
        strip = ax.fill_between(
            x, 0.0, 0.03, where=inside, transform=ax.get_xaxis_transform(), color="C2", alpha=0.6,
            linewidth=0, label="ROI",
        )
        strip.set_gid("roi")
    if view.datapoints is not None:
        (pts,) = ax.plot(
            _numpy(view.datapoints[:, 0]), _numpy(view.utility), "x", color="k", markersize=7, linestyle="none",
            label="queried",
        )
        pts.set_gid("datapoints")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("utility")
    _legend(ax, legend)
    return ax


# ---------------------------------------------------------------------- likelihood
def plot_ordinal_likelihood(
    likelihood: Any,
    f: Tensor | None = None,
    *,
    category_names: Sequence[str] | None = None,
    ax: Any = None,
) -> Any:
    r"""Category probabilities :math:`P(y \mid f)` against the latent utility ``f``.

    Args:
        likelihood: An :class:`~roial_torch.likelihoods.OrdinalLikelihood` (or a model, whose
            ``ordinal_likelihood`` is used).
        f: Utilities to evaluate (default: 400 points spanning the thresholds with a margin
            of four noise levels on either side).
        category_names: Legend entries (default ``y = 0``, ``y = 1``, ...).
        ax: Axes to draw on.

    Returns:
        The Axes; category ``y`` is the line with gid ``"category_<y>"``, the thresholds are
        dotted vertical lines with gid ``"threshold"``.
    """
    lik = getattr(likelihood, "ordinal_likelihood", likelihood)
    b = lik.thresholds.detach()
    if f is None:
        c = float(lik.noise.detach().reshape(-1)[0])
        f = torch.linspace(float(b[0]) - 4 * c - 0.2, float(b[-1]) + 4 * c + 0.2, 400, dtype=b.dtype)
    f = torch.as_tensor(f).to(b)
    with torch.no_grad():
        probs = lik.log_probs(f).exp()
    r = probs.shape[-1]
    names = list(category_names) if category_names is not None else [f"y = {k}" for k in range(r)]
    ax = _new_axes(ax)
    for k in range(r):
        (line,) = ax.plot(_numpy(f), _numpy(probs[:, k]), label=names[k])
        line.set_gid(f"category_{k}")
    for v in b.tolist():
        ax.axvline(v, color="0.5", linestyle=":", linewidth=1).set_gid("threshold")
    ax.set_xlabel("latent utility $f$")
    ax.set_ylabel(r"$P(y \mid f)$")
    ax.set_ylim(0, 1.02)
    ax.legend(loc="best", fontsize="small")
    return ax


# ---------------------------------------------------------------------- 2-D landscape
def _source_values(source: Any, space: ActionSpace, X: Tensor, quantity: str, normalize: bool) -> Tensor:
    """``N`` values of ``quantity`` at the actions ``X`` (user units)."""
    if quantity not in QUANTITIES:
        raise ValueError(f"quantity must be one of {QUANTITIES}, got {quantity!r}.")
    try:
        view = posterior_view(source, space, normalize=normalize)
    except TypeError:
        view = None
    if view is not None:
        if quantity == "label":
            return view.labels(X).double()
        mean, var = view.predict(X)
        return mean if quantity == "mean" else var.clamp_min(0).sqrt()
    # A simulated user (true utility and labels) or a plain function of user-unit actions.
    if quantity == "std":
        raise ValueError("quantity='std' needs a model or a loop (a true utility has no uncertainty).")
    if hasattr(source, "f") and hasattr(source, "true_label"):
        return (source.f(X) if quantity == "mean" else source.true_label(X)).double()
    if callable(source):
        if quantity == "label":
            raise ValueError("quantity='label' of a plain function is undefined; pass a SimulatedUser, model or loop.")
        return torch.as_tensor(source(X)).double().reshape(-1)
    raise TypeError(f"cannot plot a {type(source).__name__}: give a ROIAL loop, a model, a SimulatedUser or a function.")


def landscape_values(
    source: Any,
    space: ActionSpace,
    *,
    dims: tuple[int, int] = (0, 1),
    quantity: str = "mean",
    normalize: bool = True,
) -> tuple[Tensor, Tensor, Tensor]:
    r"""The averaged values behind :func:`plot_landscape_2d`.

    For every pair of values ``(a, b)`` taken by parameters ``dims`` among the actions of
    the finite ``space``, the mean of ``quantity`` over the actions with those two values
    (i.e. averaged over the remaining parameters, as in the paper's Fig. 4).

    Returns:
        ``(values_0, values_1, Z)``: the sorted distinct values of the two parameters
        (``n_0`` and ``n_1``) and the ``n_1 x n_0`` averages (rows: the second parameter, as
        an image is drawn), ``nan`` where no action has that pair.
    """
    if not space.is_finite:
        raise TypeError(f"plot_landscape_2d needs a finite space, got a continuous {type(space).__name__}.")
    i, j = (int(d) for d in dims)
    if i == j or not (0 <= i < space.dim and 0 <= j < space.dim):
        raise ValueError(f"dims must be two different parameter indices in 0..{space.dim - 1}, got {dims!r}.")
    X = space.candidates()
    v = _source_values(source, space, X, quantity, normalize).double().reshape(-1)
    a, ia = torch.unique(X[:, i], sorted=True, return_inverse=True)
    b, ib = torch.unique(X[:, j], sorted=True, return_inverse=True)
    flat = ib * a.numel() + ia
    total = torch.zeros(a.numel() * b.numel(), dtype=torch.float64).index_add_(0, flat, v)
    count = torch.zeros_like(total).index_add_(0, flat, torch.ones_like(v))
    Z = (total / count).reshape(b.numel(), a.numel())
    return a, b, Z


def _edges(values: np.ndarray) -> np.ndarray:
    if values.size == 1:
        return np.array([values[0] - 0.5, values[0] + 0.5])
    mid = (values[1:] + values[:-1]) / 2
    return np.concatenate([[2 * values[0] - mid[0]], mid, [2 * values[-1] - mid[-1]]])


def plot_landscape_2d(
    model_or_loop: Any,
    space: ActionSpace | None = None,
    *,
    dims: tuple[int, int] = (0, 1),
    quantity: str = "mean",
    normalize: bool = True,
    show_actions: bool = True,
    colorbar: bool = True,
    vmin: float | None = None,
    vmax: float | None = None,
    cmap: str | None = None,
    category_names: Sequence[str] | None = None,
    discrete_labels: bool | None = None,
    ax: Any = None,
) -> Any:
    r"""Heatmap over two parameters of a finite space, averaged over the others.

    Args:
        model_or_loop: What to draw:

            - a :class:`~roial_torch.loop.ROIAL` loop: its posterior (``space`` defaults to
              the loop's); the training actions are overlaid;
            - an :class:`~roial_torch.models.OrdinalPreferenceGP`: its posterior at
              ``space.normalize(actions)`` (``normalize=False``: at the actions as they are);
              its datapoints are overlaid;
            - a :class:`~roial_torch.simulation.SimulatedUser` (anything with ``f`` and
              ``true_label``) or a function of ``N x d`` user-unit actions: the truth.
        space: A finite action space (its parameter names and units label the axes).
        dims: The two parameters shown (x axis, y axis).
        quantity: ``"mean"`` (posterior mean / true utility), ``"std"`` (posterior standard
            deviation) or ``"label"`` (predicted category of the posterior mean / true
            label; averaged, so fractional).
        normalize: For a bare model, whether it takes unit-cube inputs (as ROIAL's does).
        show_actions: Overlay the sampled actions (``"x"`` markers, gid ``"actions"``).
        colorbar: Add a colorbar (``mesh.colorbar`` of the heatmap).
        vmin, vmax, cmap: Colour scale. For ``quantity="label"`` with a known number of
            categories ``r`` the scale is the categories' (``vmin`` and ``vmax`` unused).
        category_names: For ``quantity="label"``: the colour bar's tick labels (default: the
            source's ``category_names``, else ``0 .. r-1``).
        discrete_labels: For ``quantity="label"``: ``True`` draws one colour per category
            (a :class:`~matplotlib.colors.BoundaryNorm`, colour-bar ticks at the band
            centres labelled with the names); ``False`` a continuous scale on
            ``[0, r - 1]`` (labels averaged over other parameters are fractional), ticks
            still at the categories. Default: discrete when every drawn value is a whole
            category (a 2-D space, or one action per pair of values).
        ax: Axes to draw on.

    Returns:
        The Axes; the heatmap is a ``QuadMesh`` with gid ``"heatmap"`` whose array is the
        ``Z`` of :func:`landscape_values`.
    """
    if space is None:
        space = getattr(model_or_loop, "space", None)
        if space is None:
            raise TypeError("space is required unless a ROIAL loop is given.")
    a, b, Z = landscape_values(model_or_loop, space, dims=dims, quantity=quantity, normalize=normalize)
    i, j = (int(d) for d in dims)
    r = _num_categories(model_or_loop) if quantity == "label" else None
    ax = _new_axes(ax)
    if r is not None:  # the categories' scale: one colour band per category when discrete
        discrete = _integral(Z) if discrete_labels is None else bool(discrete_labels)
        colours, norm = _label_scale(r, cmap, discrete)
        scale = dict(cmap=colours, norm=norm)
    else:
        discrete = False
        scale = dict(vmin=vmin, vmax=vmax, cmap=cmap or ("viridis" if quantity != "std" else "magma"))
    mesh = ax.pcolormesh(_edges(_numpy(a)), _edges(_numpy(b)), _numpy(Z), shading="flat", **scale)
    mesh.set_gid("heatmap")
    if colorbar:
        title = {"mean": "utility", "std": "posterior std", "label": "label"}[quantity]
        averaged = space.dim > 2 and not discrete
        cbar = ax.figure.colorbar(mesh, ax=ax, label=f"{title} (averaged)" if averaged else title)
        if r is not None:
            _label_colorbar(cbar, _category_names(model_or_loop, r, category_names))
    if show_actions:
        actions = _sampled_actions(model_or_loop, space, normalize)
        if actions is not None and actions.shape[0]:
            (pts,) = ax.plot(
                _numpy(actions[:, i]), _numpy(actions[:, j]), "x", color="red", markersize=6, linestyle="none",
                label="sampled",
            )
            pts.set_gid("actions")
    ax.set_xlabel(_axis_label(space, i, f"x{i + 1}"))
    ax.set_ylabel(_axis_label(space, j, f"x{j + 1}"))
    return ax


def _num_categories(source: Any) -> int | None:
    try:
        return posterior_view(source).num_categories
    except TypeError:
        return getattr(source, "num_categories", None)


def _sampled_actions(source: Any, space: ActionSpace, normalize: bool) -> Tensor | None:
    if hasattr(source, "sampled_actions"):
        return source.sampled_actions
    try:
        return posterior_view(source, space, normalize=normalize).datapoints
    except TypeError:
        return None


# ---------------------------------------------------------------------- confusion matrix
def plot_confusion_matrix(
    report_or_matrix: Any,
    *,
    category_names: Sequence[str] | None = None,
    normalize: str | None = "column",
    annotate: bool = True,
    title: str | None = None,
    ax: Any = None,
) -> Any:
    r"""Reported (rows) versus predicted (columns) validation labels, ROI block outlined.

    Args:
        report_or_matrix: A :class:`~roial_torch.loop.ValidationReport` or an ``r x r``
            count matrix ``C[reported, predicted]``.
        category_names: Tick labels (default: the report's, else ``0 .. r-1``).
        normalize: ``"column"`` (default, as in the paper): each column divided by its sum,
            the fraction of the actions predicted in a category that got each reported
            label; ``"row"``: each row by its sum; ``None``: counts. Empty columns (rows)
            are ``nan`` and left blank.
        annotate: Write the value (and the count) in each cell.
        title: The Axes title; the ROA-vs-ROI agreement goes on a second line under it (set
            the title here rather than with ``ax.set_title`` afterwards, which replaces the
            agreement).
        ax: Axes to draw on.

    Returns:
        The Axes. The image (gid ``"confusion"``) holds the drawn matrix; two rectangles
        with gid ``"roi_block"`` outline the region-of-avoidance cell ``(0, 0)`` and the
        block of the other categories, so the off-diagonal blocks are the ROA/ROI
        confusions (see :func:`roi_block`).
    """
    if hasattr(report_or_matrix, "confusion"):  # a ValidationReport
        C = _numpy(report_or_matrix.confusion)
        if category_names is None:
            category_names = getattr(report_or_matrix, "category_names", None)
    else:
        C = _numpy(report_or_matrix)
    if C.ndim != 2 or C.shape[0] != C.shape[1] or C.shape[0] < 2:
        raise ValueError(f"the confusion matrix must be r x r with r >= 2, got shape {C.shape}.")
    if normalize not in NORMALIZATIONS:
        raise ValueError(f"normalize must be 'column', 'row' or None, got {normalize!r}.")
    r = C.shape[0]
    names = list(category_names) if category_names is not None else [str(k) for k in range(r)]
    if len(names) != r:
        raise ValueError(f"{r} categories, but {len(names)} category names.")
    with np.errstate(invalid="ignore", divide="ignore"):
        if normalize == "column":
            M = C / C.sum(0, keepdims=True)
        elif normalize == "row":
            M = C / C.sum(1, keepdims=True)
        else:
            M = C.astype(float)
    from matplotlib.patches import Rectangle

    ax = _new_axes(ax)
    im = ax.imshow(M, cmap="Blues", vmin=0, vmax=1 if normalize else max(1.0, float(np.nanmax(M))), origin="upper")
    im.set_gid("confusion")
    if annotate:
        for y in range(r):
            for x in range(r):
                if np.isnan(M[y, x]):
                    continue
                text = f"{M[y, x]:.2f}\n({int(C[y, x])})" if normalize else f"{int(C[y, x])}"
                dark = M[y, x] > (0.6 if normalize else 0.6 * np.nanmax(M))
                ax.text(x, y, text, ha="center", va="center", fontsize="small", color="white" if dark else "black")
    for xy, size in (((-0.5, -0.5), 1), ((0.5, 0.5), r - 1)):
        rect = Rectangle(xy, size, size, fill=False, edgecolor="red", linewidth=2.5)
        rect.set_gid("roi_block")
        ax.add_patch(rect)
    ax.set_xticks(range(r), names, rotation=30, ha="right")
    ax.set_yticks(range(r), names)
    ax.set_xlabel("predicted")
    ax.set_ylabel("reported")
    B = roi_block(C)
    n = B.sum()
    lines = [] if title is None else [title]
    if n:
        lines.append(f"ROA vs ROI agreement {(B[0, 0] + B[1, 1]) / n:.2f} ({int(n)} trials)")
    if lines:
        ax.set_title("\n".join(lines), fontsize="medium")
    return ax


# ---------------------------------------------------------------------- learning curves
def plot_learning_curves(
    results: Mapping[str, Any],
    *,
    trials: Sequence[float] | np.ndarray | None = None,
    xlabel: str = "trial",
    ylabel: str = "held-out label error",
    std: bool = True,
    band: str = "std",
    count_label: str = "seeds",
    legend: str | None = "best",
    ax: Any = None,
) -> Any:
    r"""Mean (line) and mean :math:`\pm` standard deviation (band) over seeds, per method.

    Args:
        results: Method name -> ``seeds x T`` array (a 1-D array is one seed) of an error
            measured after each of ``T`` evaluation points. ``nan`` entries (a seed not
            evaluated there) are ignored.
        trials: The ``T`` trial numbers of the columns (default ``1 .. T``).
        xlabel, ylabel: Axis labels.
        std: Draw the band.
        band: ``"std"``: mean :math:`\pm` the standard deviation over seeds (population,
            ``ddof=0``); ``"sem"``: mean :math:`\pm` the standard error of the mean
            (``ddof=1`` standard deviation over :math:`\sqrt{n}`, ``n`` the seeds counted at
            that point; no band where ``n < 2``).
        count_label: What the rows are, for the legend (``"ROIAL (5 seeds)"``).
        legend: ``"best"``, ``"outside"`` (right of the axes, clear of the curves) or ``None``.
        ax: Axes to draw on.

    Returns:
        The Axes; method ``name``'s mean line has gid ``"mean_<name>"`` and its band
        ``"std_<name>"`` (``"sem_<name>"`` for the standard error).

    Example:
        >>> plot_learning_curves({"ROIAL": errors_roial, "random": errors_random},
        ...                      trials=[5, 10, 15, 20])
    """
    if not results:
        raise ValueError("results is empty: give at least one method.")
    if band not in ("std", "sem"):
        raise ValueError(f"band must be 'std' or 'sem', got {band!r}.")
    ax = _new_axes(ax)
    for k, (name, values) in enumerate(results.items()):
        E = _numpy(values)
        if E.ndim == 1:
            E = E[None, :]
        if E.ndim != 2:
            raise ValueError(f"results[{name!r}] must be seeds x trials, got shape {E.shape}.")
        T = E.shape[1]
        x = np.arange(1, T + 1) if trials is None else np.asarray(trials, dtype=float)
        if x.shape != (T,):
            raise ValueError(f"trials has {x.size} entries but results[{name!r}] has {T} columns.")
        with warnings.catch_warnings():  # an all-nan column is a nan mean, not a warning
            warnings.simplefilter("ignore", RuntimeWarning)
            m = np.nanmean(E, axis=0)
            if band == "std":
                s = np.nanstd(E, axis=0)
            else:
                n = np.sum(~np.isnan(E), axis=0)
                s = np.where(n > 1, np.nanstd(E, axis=0, ddof=1) / np.sqrt(np.maximum(n, 1)), np.nan)
        color = f"C{k % 10}"
        (line,) = ax.plot(x, m, color=color, label=f"{name} ({E.shape[0]} {count_label})")
        line.set_gid(f"mean_{name}")
        if std:
            patch = ax.fill_between(x, m - s, m + s, color=color, alpha=0.2, linewidth=0)
            patch.set_gid(f"{band}_{name}")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    _legend(ax, legend)
    return ax


# ---------------------------------------------------------------------- figure-level views
def _new_figure(fig: Any, nrows: int, ncols: int, figsize: tuple[float, float]) -> tuple[Any, np.ndarray]:
    import matplotlib.pyplot as plt

    if fig is None:  # constrained layout keeps the labels of neighbouring panels apart
        fig, axes = plt.subplots(nrows, ncols, figsize=figsize, squeeze=False, layout="constrained")
        return fig, axes
    fig.clear()
    return fig, np.asarray(fig.subplots(nrows, ncols, squeeze=False))


def plot_pair_landscapes(
    sources: Any,
    space: ActionSpace | None = None,
    *,
    quantity: str = "mean",
    titles: Sequence[str] | None = None,
    show_actions: bool = True,
    share_scale: bool = True,
    fig: Any = None,
    panel_size: float = 2.6,
) -> Any:
    r"""Every parameter-pair panel of a ``d``-D landscape, averaged over the other parameters.

    The paper's landscape figure: for a ``d``-parameter finite space, the ``d (d - 1) / 2``
    heatmaps of :func:`plot_landscape_2d`, one per pair, each averaged over the remaining
    parameters; for several participants (loops, models or simulated users) one row each.

    Args:
        sources: One loop / model / :class:`~roial_torch.simulation.SimulatedUser`, or a
            sequence of them (one row each).
        space: The finite space (default: the first loop's).
        quantity: ``"mean"``, ``"std"`` or ``"label"`` (see :func:`plot_landscape_2d`).
        titles: Row titles (e.g. participant ids).
        show_actions: Overlay the sampled actions.
        share_scale: One colour scale for all panels (else one per panel).
        fig: A Figure to draw into (cleared); default a new one.
        panel_size: Inches per panel.

    Returns:
        The Figure; its axes are ``rows x pairs``, panel ``(i, k)`` has gid ``"pair_<a>_<b>"``.
    """
    rows = list(sources) if isinstance(sources, (list, tuple)) else [sources]
    if not rows:
        raise ValueError("sources is empty.")
    if space is None:
        space = getattr(rows[0], "space", None)
        if space is None:
            raise TypeError("space is required unless a ROIAL loop is given.")
    if space.dim < 2:
        raise ValueError(f"pair panels need at least 2 parameters, got {space.dim}.")
    pairs = [(a, b) for a in range(space.dim) for b in range(a + 1, space.dim)]
    if titles is not None and len(titles) != len(rows):
        raise ValueError(f"{len(rows)} rows but {len(titles)} titles.")
    grids = [[landscape_values(src, space, dims=p, quantity=quantity) for p in pairs] for src in rows]
    vmin = vmax = None
    r = _num_categories(rows[0]) if quantity == "label" else None
    discrete = r is not None and all(_integral(Z) for row in grids for (_, _, Z) in row)
    if share_scale:
        finite = np.concatenate([_numpy(Z).ravel() for row in grids for (_, _, Z) in row])
        finite = finite[np.isfinite(finite)]
        vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (None, None)
    fig, axes = _new_figure(fig, len(rows), len(pairs), (panel_size * len(pairs), panel_size * len(rows)))
    for i, src in enumerate(rows):
        for k, p in enumerate(pairs):
            ax = axes[i, k]
            plot_landscape_2d(src, space, dims=p, quantity=quantity, show_actions=show_actions,
                              colorbar=not share_scale, vmin=vmin, vmax=vmax, discrete_labels=discrete, ax=ax)
            ax.set_gid(f"pair_{p[0]}_{p[1]}")
        if titles is not None:
            axes[i, 0].annotate(titles[i], xy=(-0.45, 0.5), xycoords="axes fraction", rotation=90, va="center",
                                ha="center", fontsize="large")
    if share_scale and vmin is not None:
        mesh = next(c for c in axes[0, 0].collections if c.get_gid() == "heatmap")
        label = {"mean": "utility", "std": "posterior std", "label": "label"}[quantity]
        averaged = space.dim > 2 and not discrete
        cbar = fig.colorbar(mesh, ax=list(axes.ravel()),
                            label=f"{label} (averaged over the other parameters)" if averaged else label, shrink=0.9)
        if r is not None:
            _label_colorbar(cbar, _category_names(rows[0], r, None))
    return fig


def _population_views(population: Any, what: str, participants: Any) -> tuple[list[PosteriorView], list[str]]:
    """The :class:`PosteriorView` of the shared landscape and of each chosen participant's utility or deviation."""
    model, space = population.model, population.space
    names = list(population.names)
    chosen = names if participants is None else [names[i] if is_integer(i) else i for i in participants]
    unknown = [n for n in chosen if n not in names]
    if unknown:
        raise ValueError(f"no participant named {unknown[0]!r}; the population has {names}.")
    b = model.participant_ordinal.thresholds.detach()
    data = model.datapoints

    def unit(X: Tensor) -> Tensor:
        return space.normalize(X).to(data)

    def shared(X: Tensor) -> tuple[Tensor, Tensor]:
        return model.shared_posterior(unit(X))

    views = [PosteriorView(predict=shared, thresholds=b.mean(0), space=space)]
    for n in chosen:
        q = names.index(n)
        if what == "utility":
            def predict(X: Tensor, q: int = q) -> tuple[Tensor, Tensor]:
                with torch.no_grad():
                    return model.participant_posterior(unit(X), q)
        else:
            def predict(X: Tensor, q: int = q) -> tuple[Tensor, Tensor]:
                return model.personal_posterior(unit(X), q)
        mine = model.participants == q
        views.append(PosteriorView(predict=predict, thresholds=b[q], space=space,
                                   datapoints=space.unnormalize(data[mine, :-1]), utility=model.utility.detach()[mine]))
    return views, ["population (shared)"] + [f"{n}{' (deviation)' if what == 'deviation' else ''}" for n in chosen]


def plot_population_landscapes(
    population: Any,
    *,
    what: str = "utility",
    quantity: str = "mean",
    participants: Sequence[Any] | None = None,
    show_actions: bool = True,
    share_scale: bool = True,
    fig: Any = None,
    panel_size: float = 2.6,
) -> Any:
    r"""A population's landscapes: the shared landscape on top, then one row per participant.

    Every parameter-pair panel of :func:`plot_pair_landscapes`, each averaged over the other
    parameters: row 0 is the posterior of the landscape everyone shares, :math:`g`; the rows
    below are each participant's utility :math:`f_p = \sqrt{s_p} g + \sqrt{1 - s_p} h_p`
    (``what="utility"``) or their own deviation :math:`h_p` (``what="deviation"``), with their
    tried actions overlaid. Every component has unit prior variance, so one colour scale
    compares them.

    Args:
        population: A fitted :class:`~roial_torch.population.Population` on a finite space of
            at least 2 parameters.
        what: ``"utility"`` or ``"deviation"``: what each participant's row shows.
        quantity: ``"mean"`` (posterior mean) or ``"std"`` (posterior standard deviation).
        participants: Which participants (names or indices; default all, in order).
        show_actions: Overlay each participant's tried actions on their row.
        share_scale: One colour scale for all panels.
        fig: A Figure to draw into (cleared).
        panel_size: Inches per panel.

    Returns:
        The Figure: ``(1 + participants) x pairs`` axes (gids ``"pair_<a>_<b>"``), each row's
        first panel titled (on the left) ``"population (shared)"`` or the participant's name.

    Raises:
        ValueError: For another ``what`` or ``quantity``, an unknown participant, a space of one
            parameter.
        TypeError: For a continuous space (the panels average over a finite space's actions).

    Example:
        >>> fig = plot_population_landscapes(population)              # shared on top, a row each
        >>> fig = plot_population_landscapes(population, what="deviation", participants=[0, 1])
    """
    if what not in ("utility", "deviation"):
        raise ValueError(f"what must be 'utility' or 'deviation', got {what!r}.")
    if quantity not in ("mean", "std"):
        raise ValueError(f"quantity must be 'mean' or 'std' (the shared landscape has no labels), got {quantity!r}.")
    views, titles = _population_views(population, what, participants)
    fig = plot_pair_landscapes(views, population.space, quantity=quantity, show_actions=show_actions,
                               share_scale=share_scale, fig=fig, panel_size=panel_size)
    rows = np.asarray([a for a in fig.axes if (a.get_gid() or "").startswith("pair_")]).reshape(len(views), -1)
    for row, title in zip(rows, titles):  # above each row, clear of the axis labels
        row[0].set_title(title, loc="left", fontsize="medium", fontweight="bold")
    return fig


def plot_posterior_strip(
    models: Sequence[Any],
    X: Tensor,
    *,
    space: ActionSpace | None = None,
    roi_lambda: float | None = None,
    titles: Sequence[str] | None = None,
    true_utility: Callable[[Tensor], Tensor] | Tensor | None = None,
    true_threshold: float | None = None,
    fig: Any = None,
    panel_size: tuple[float, float] = (3.6, 2.8),
) -> Any:
    r"""The 1-D posterior and its ROI after successive trials, side by side (the paper's Fig. 1).

    Args:
        models: The models after each shown iteration (``ROIAL.model`` is a new model after
            every answer, so keeping ``loop.model`` after trials 1, 3, 5 and 20 gives the
            snapshots), or :class:`PosteriorView` objects.
        X: ``N x 1`` points to draw at, in user units when ``space`` is given.
        space: The 1-D space whose unit interval the models live on (``None``: ``X`` in the
            models' coordinates).
        roi_lambda: The ROI's :math:`\lambda` (band :math:`\pm|\lambda|\sigma` and ROI strip).
        titles: Panel titles (default ``"after trial k"`` with ``k`` the number of datapoints).
        true_utility, true_threshold: Drawn in every panel (see :func:`plot_posterior_1d`).
        fig: A Figure to draw into (cleared); default a new one (constrained layout).
        panel_size: Inches per panel.

    Returns:
        The Figure (one Axes per model, shared y axis) with one figure legend to the right of
        the panels (``fig.legends[0]``), off the data; no Axes has a legend of its own. (The
        legend sits outside the panels under constrained layout; ``fig.tight_layout()``
        replaces that layout and the legend then overlaps the last panel.)
    """
    if not models:
        raise ValueError("models is empty.")
    fig, axes = _new_figure(fig, 1, len(models), (panel_size[0] * len(models), panel_size[1]))
    axes = axes[0]
    for k, m in enumerate(models):
        view = posterior_view(m, space)
        plot_posterior_1d(view, X, roi_lambda=roi_lambda, true_utility=true_utility, true_threshold=true_threshold,
                          legend=None, ax=axes[k])
        n = 0 if view.datapoints is None else view.datapoints.shape[0]
        axes[k].set_title(titles[k] if titles is not None else f"{n} datapoint{'s' if n != 1 else ''}")
        if k:
            axes[k].set_ylabel("")
    lo = min(a.get_ylim()[0] for a in axes)
    hi = max(a.get_ylim()[1] for a in axes)
    for a in axes:
        a.set_ylim(lo, hi)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right upper", fontsize="small")
    return fig
