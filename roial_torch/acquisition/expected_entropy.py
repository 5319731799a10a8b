r"""Gaussian expectations of the conditional entropies, tabulated once per setting.

The information gain needs :math:`G(\mu, \sigma) = E[h(\mu + \sigma T)]`,
:math:`T \sim N(0, 1)`, for two fixed functions ``h`` of a standardised latent value ``z``:

- the ordinal conditional entropy :math:`h_o(z) = H[P(y \mid f = c_o z)]`, which depends on
  the hyperparameters only through the threshold gaps in units of ``c_o``
  (:func:`ordinal_entropy_table`: one table per setting, cached);
- the binary entropy of the preference link, :math:`h_p(z) = H_b(g(z))` with
  ``z = Delta / c_p`` (:func:`preference_entropy_table`: one table per link, cached).

Both vanish far from their thresholds, are analytic in a strip around the real axis
(half-width ``pi`` for the logistic, about ``2.8`` for the probit link) and are sharper than the
posterior: the trap of ``docs/benchmark-information.md``. A table turns every later call into
a lookup of 16 polynomial coefficients.

**Coordinates.** Two regions, each a bicubic spline on a regular grid (interpolating, not a
fit, ``scipy.interpolate.RectBivariateSpline`` with ``s = 0``, stored as the 16 monomial
coefficients of each cell):

- narrow posteriors, :math:`\sigma \le \sigma_A = 3`: ``(mu, tau)`` with
  :math:`\tau = \sqrt{\sigma^2 + a^2} - a` (``a = 1/2``), smooth in the variance at
  :math:`\sigma = 0` (``G`` is even in ``sigma``) and like ``sigma`` beyond, tabulating
  :math:`G - h(\mu)` (zero at :math:`\sigma = 0`);
- wide posteriors, :math:`\sigma \ge \sigma_A`: ``(x, nu)`` with
  :math:`x = (\mu - z_c)/\sigma`, :math:`\nu = \sigma_A / \sigma \in (0, 1]`, tabulating
  :math:`K = \sigma G`, which tends to :math:`M_0 \varphi(x)` as :math:`\nu \to 0`
  (:math:`M_0 = \int h`) and is analytic in ``nu`` there (a series in :math:`1/\sigma`), so
  the table covers every :math:`\sigma` up to infinity.

Outside the tabulated ``mu`` (resp. ``x``) range ``G`` is below ``1e-9`` and the boundary
value is returned (coordinates are clamped).

**Node values** are trapezoidal sums over ``h`` sampled every ``delta = 0.1`` (narrow
region, one FFT convolution per row) or ``0.25`` (wide region) on its support
(``h < 1e-9`` outside). The integrand is analytic in a strip of half-width ``d``
(``d = pi`` logit, ``2.8`` probit; the Gaussian is entire), so the trapezoidal error is of
order :math:`e^{-2\pi d / \delta} + e^{-2\pi^2 \sigma^2 / \delta^2}`, below ``1e-30`` at
every tabulated :math:`\sigma > 0`.

Each region extends four cells past :math:`\sigma_A`, so that no query falls in the end
cell of a spline, where interpolating splines are least accurate (measured 10x).

**Measured interpolation error** (``tests/acquisition/test_expected_entropy.py``, against
a dense Gauss-Legendre reference at random points with ``sigma`` from ``0`` to ``1e4``,
even and uneven thresholds): below ``3.5e-7`` nats (logit) and ``5.9e-7`` (probit), float64;
exactly ``h(mu)`` at ``sigma = 0``. Building a table takes 30-150 ms.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from functools import lru_cache

import torch
from botorch.utils.probability.utils import log_ndtr
from scipy.interpolate import RectBivariateSpline
from torch import Tensor
from torch.nn.functional import softplus

from roial_torch.likelihoods.links import cdf, validate_link

#: Half-width (units of the link's scale) beyond the outer thresholds where ``h`` < 1e-9.
_SUPPORT = {"logit": 24.0, "probit": 8.0}
_SIGMA_A = 3.0  # boundary between the narrow and the wide region
_TAU_A = 0.5  # ``a`` in tau = sqrt(sigma^2 + a^2) - a
_STEP_Z = 0.1  # spacing of the samples of h for the trapezoidal sums (narrow region)
_STEP_Z_WIDE = 0.25  # the same for the wide region
_SIGMA_WINDOW = 8.5  # Gaussian half-width kept, in sigmas (mass beyond: 2e-17)
_OVERLAP = 4  # cells of each region beyond sigma_A
_STEP = {"tau": 0.05, "x": 0.1, "nu": 0.025}  # table spacings (mu: _STEP_Z)


def binary_entropy(z: Tensor, link: str) -> Tensor:
    r"""Entropy (nats) of a Bernoulli with success probability ``g(z)``, in log space."""
    if link == "logit":
        # H = log(1 + e^{-|z|}) + |z| sigmoid(-|z|)
        a = z.abs()
        return softplus(-a) + a * torch.sigmoid(-a)
    lp, lq = log_ndtr(z), log_ndtr(-z)
    return -(lp.exp() * lp + lq.exp() * lq)


def ordinal_entropy(z: Tensor, offsets: Tensor, link: str) -> Tensor:
    r"""Entropy of the ordinal label at ``f = c_o z``: thresholds at ``offsets`` (units ``c_o``).

    :math:`-\sum_y p_y \log p_y` with :math:`p_y = P(y' \ge y) - P(y' \ge y + 1)`,
    :math:`P(y' \ge k) = g(z - \beta_k)`: differences of probabilities, whose absolute
    rounding error (1e-16) is all that matters in :math:`p \log p`.
    """
    tail = cdf(z.unsqueeze(-1) - offsets.to(z), link)
    full = torch.cat([torch.ones_like(tail[..., :1]), tail, torch.zeros_like(tail[..., :1])], -1)
    p = (full[..., :-1] - full[..., 1:]).clamp_min(0)
    return -(p * torch.log(p.clamp_min(torch.finfo(p.dtype).tiny))).sum(-1)


class ExpectedEntropyTable:
    r"""Bicubic-spline table of :math:`G(\mu, \sigma) = E[h(\mu + \sigma T)]` (see the module).

    Args:
        entropy: ``h``, elementwise on a tensor of ``z`` values of any floating dtype (the
            table is built in float64; calls evaluate ``h(mean)``, see below).
        support: ``(lo, hi)`` outside which ``h`` is negligible (below ~1e-9).

    Calling the table with ``mean`` and ``variance`` (in the units of ``z``, any matching
    shapes, any floating dtype) returns ``G`` of their broadcast shape, differentiable in
    both (the spline's own derivative; finite at ``variance = 0``). The narrow region
    tabulates :math:`G - h(\mu)`, which vanishes at :math:`\sigma = 0`: a known value's
    entropy is ``h(mu)`` to rounding, and the error shrinks like :math:`\sigma^2` below
    :math:`\sigma \approx 1`.
    """

    def __init__(self, entropy: Callable[[Tensor], Tensor], support: tuple[float, float]) -> None:
        lo, hi = support
        self.entropy = entropy
        self.center = 0.5 * (lo + hi)
        half = 0.5 * (hi - lo)
        # narrow region: (mu, tau); mu on the grid of the samples of h, so that the
        # trapezoidal sums are one discrete convolution per row
        # each region extends _OVERLAP cells past sigma_A, so that no query uses an end cell
        # of a spline (where interpolating splines are least accurate: measured 10x)
        tau_a = math.sqrt(_SIGMA_A**2 + _TAU_A**2) - _TAU_A
        tau = _STEP["tau"] * torch.arange(math.ceil(tau_a / _STEP["tau"]) + _OVERLAP + 1, dtype=torch.float64)
        sigma = torch.sqrt((tau + _TAU_A) ** 2 - _TAU_A**2)
        reach = half + _SIGMA_WINDOW * float(sigma[-1])
        mu = _grid(self.center, reach, _STEP_Z)
        h_mu = entropy(mu)
        # tabulated: D = G - h(mu), exactly 0 at sigma = 0 (so that the information of a
        # known value vanishes to rounding) and O(sigma^2) with its derivatives nearby
        smoothed = _convolve(h_mu, sigma[1:].tolist()) - h_mu.unsqueeze(-1)
        values_a = torch.cat([torch.zeros_like(h_mu).unsqueeze(-1), smoothed], -1)
        # wide region: (x, nu), K = sigma G; K(x, 0) = M_0 phi(x). sigma >= 3 allows
        # coarser samples of h (trapezoidal error e^{-2 pi d / 0.25} < 1e-30)
        z = _grid(self.center, half, _STEP_Z_WIDE)
        hz = entropy(z)
        nu = _STEP["nu"] * torch.arange(round(1 / _STEP["nu"]) + _OVERLAP + 1, dtype=torch.float64)
        x = _grid(0.0, half * float(nu[-1]) / _SIGMA_A + _SIGMA_WINDOW, _STEP["x"])
        rows = []
        for n in nu.tolist():
            if n == 0:
                rows.append(_STEP_Z_WIDE * hz.sum() * torch.exp(-0.5 * x * x) / math.sqrt(2 * math.pi))
            else:
                s = _SIGMA_A / n
                rows.append(s * _smooth(z, hz, self.center + x * s, s))
        values_b = torch.stack(rows, -1)
        coef_a = _cell_coefficients(mu, tau, values_a)
        coef_b = _cell_coefficients(x, nu, values_b)
        self._axes = (mu, tau, x, nu)
        self._coef64 = torch.cat([coef_a.reshape(-1, 16), coef_b.reshape(-1, 16)])
        self._offset_b = coef_a.shape[0] * coef_a.shape[1]
        self._shape_a = coef_a.shape[:2]
        self._shape_b = coef_b.shape[:2]
        self._cache: dict[tuple[torch.dtype, torch.device], Tensor] = {}

    def _coefficients(self, like: Tensor) -> Tensor:
        key = (like.dtype, like.device)
        if key not in self._cache:
            self._cache[key] = self._coef64.to(dtype=like.dtype, device=like.device)
        return self._cache[key]

    def __call__(self, mean: Tensor, variance: Tensor) -> Tensor:
        mean, variance = torch.broadcast_tensors(mean, variance)
        coef = self._coefficients(mean)
        mu_axis, tau_axis, x_axis, nu_axis = self._axes
        wide = variance > _SIGMA_A**2
        # narrow: tau = sqrt(v + a^2) - a (finite derivative at v = 0)
        v_a = torch.where(wide, torch.zeros_like(variance), variance)
        tau = torch.sqrt(v_a + _TAU_A**2) - _TAU_A
        ia, ua = _locate(mean, mu_axis)
        ja, va = _locate(tau, tau_axis)
        # wide: nu = sigma_A / sigma, x = (mu - center) / sigma
        v_b = torch.where(wide, variance, torch.full_like(variance, _SIGMA_A**2))
        inv_sigma = torch.rsqrt(v_b)
        ib, ub = _locate((mean - self.center) * inv_sigma, x_axis)
        jb, vb = _locate(_SIGMA_A * inv_sigma, nu_axis)
        cell = torch.where(
            wide,
            self._offset_b + ib * self._shape_b[1] + jb,
            ia * self._shape_a[1] + ja,
        )
        u = torch.where(wide, ub, ua)
        v = torch.where(wide, vb, va)
        # 16 coefficients per point, laid out 4 x 4 x points so that Horner's rule runs on
        # contiguous rows (about 3x faster than small trailing dimensions)
        c = coef.index_select(0, cell.reshape(-1)).t().contiguous().view(4, 4, -1)
        u, v = u.reshape(-1), v.reshape(-1)
        row = c[:, 3]
        for j in (2, 1, 0):
            row = torch.addcmul(c[:, j], row, v)
        value = row[3]
        for i in (2, 1, 0):
            value = torch.addcmul(row[i], value, u)
        value = value.reshape(cell.shape)
        return torch.where(wide, value * inv_sigma, value + self.entropy(mean))


def _grid(center: float, reach: float, step: float) -> Tensor:
    """``center + step * k`` for ``|k| <= ceil(reach / step)``."""
    n = math.ceil(reach / step - 1e-9)
    return center + step * torch.arange(-n, n + 1, dtype=torch.float64)


def _convolve(h: Tensor, sigmas: Sequence[float]) -> Tensor:
    r"""Trapezoidal :math:`\int h(z) \varphi((z - \mu)/\sigma)/\sigma\, dz` at the sample points.

    One discrete convolution of the samples ``h`` with the sampled Gaussian per ``sigma``
    (by FFT, zero-padded: no wrap-around), ``len(h) x len(sigmas)``.
    """
    reach = [math.ceil(_SIGMA_WINDOW * s / _STEP_Z) for s in sigmas]
    size = 1 << math.ceil(math.log2(h.numel() + 2 * max(reach) + 1))
    spectrum = torch.fft.rfft(h, size)
    out = []
    for s, r in zip(sigmas, reach):
        t = _STEP_Z * torch.arange(-r, r + 1, dtype=torch.float64) / s
        kernel = torch.exp(-0.5 * t * t) * (_STEP_Z / (s * math.sqrt(2 * math.pi)))
        full = torch.fft.irfft(spectrum * torch.fft.rfft(kernel, size), size)
        out.append(full[r : r + h.numel()])
    return torch.stack(out, -1)


def _smooth(z: Tensor, hz: Tensor, mu: Tensor, sigma: float) -> Tensor:
    r"""Trapezoidal :math:`\int h(z) \varphi((z - \mu)/\sigma)/\sigma\, dz` at every ``mu``."""
    t = (z - mu.unsqueeze(-1)) / sigma
    return (torch.exp(-0.5 * t * t) @ hz) * (_STEP_Z_WIDE / (sigma * math.sqrt(2 * math.pi)))


def _cell_coefficients(x: Tensor, y: Tensor, values: Tensor) -> Tensor:
    r"""Monomial coefficients ``(nx-1) x (ny-1) x 4 x 4`` of the interpolating bicubic spline.

    The spline is a bicubic polynomial on each grid cell, so its values and derivatives
    ``f, f_x, f_y, f_xy`` at the four corners determine the cell exactly (bicubic Hermite):
    ``p(u, v) = sum_ij C_ij u^i v^j`` with local coordinates ``u, v`` in ``[0, 1]``.
    """
    xn, yn, fn = x.numpy(), y.numpy(), values.numpy()
    spline = RectBivariateSpline(xn, yn, fn, kx=3, ky=3, s=0)
    hx, hy = float(x[1] - x[0]), float(y[1] - y[0])
    f = torch.as_tensor(spline(xn, yn))
    fx = torch.as_tensor(spline(xn, yn, dx=1)) * hx
    fy = torch.as_tensor(spline(xn, yn, dy=1)) * hy
    fxy = torch.as_tensor(spline(xn, yn, dx=1, dy=1)) * (hx * hy)

    F = torch.empty(f.shape[0] - 1, f.shape[1] - 1, 4, 4, dtype=torch.float64)
    for row, (g, g_y) in enumerate(((f, fy), (f, fy), (fx, fxy), (fx, fxy))):
        i = slice(None, -1) if row % 2 == 0 else slice(1, None)  # corner u = 0 or 1
        F[..., row, 0], F[..., row, 1] = g[i, :-1], g[i, 1:]
        F[..., row, 2], F[..., row, 3] = g_y[i, :-1], g_y[i, 1:]
    M = torch.tensor([[1.0, 0, 0, 0], [0, 0, 1, 0], [-3, 3, -2, -1], [2, -2, 1, 1]], dtype=torch.float64)
    # C = M F M^T as two plain matrix products
    FM = (F.reshape(-1, 4) @ M.T).reshape(F.shape)
    return (FM.transpose(-1, -2).reshape(-1, 4) @ M.T).reshape(F.shape).transpose(-1, -2)


def _locate(t: Tensor, axis: Tensor) -> tuple[Tensor, Tensor]:
    """Cell index and local coordinate in ``[0, 1]`` of ``t`` on a uniform ``axis`` (clamped)."""
    lo, step, cells = float(axis[0]), float(axis[1] - axis[0]), axis.numel() - 1
    s = ((t - lo) / step).clamp(0, cells)
    i = s.detach().floor().clamp_max(cells - 1)
    return i.long(), s - i


@lru_cache(maxsize=4)
def preference_entropy_table(link: str) -> ExpectedEntropyTable:
    r"""The table of :math:`E[H_b(g(\Delta / c_p))]` in units of ``c_p`` (one per link)."""
    validate_link(link)
    w = _SUPPORT[link]
    return ExpectedEntropyTable(lambda z: binary_entropy(z, link), (-w, w))


@lru_cache(maxsize=16)
def _ordinal_table(offsets: tuple[float, ...], link: str) -> ExpectedEntropyTable:
    beta = torch.tensor(offsets, dtype=torch.float64)
    w = _SUPPORT[link]
    return ExpectedEntropyTable(lambda z: ordinal_entropy(z, beta, link), (offsets[0] - w, offsets[-1] + w))


def ordinal_entropy_table(thresholds: Sequence[float] | Tensor, noise: float | Tensor, link: str) -> tuple[ExpectedEntropyTable, float]:
    r"""The table of :math:`E[H(y \mid f)]` for these thresholds and ``c_o``, and its origin.

    The table's ``z`` is :math:`(f - b_1)/c_o`; it is cached by the gaps in units of
    ``c_o`` (values, not tensors), so a refit that changes them builds a new one
    (about 30 ms) and a shift of all thresholds does not.

    Returns:
        ``(table, b_1)``: evaluate ``table((m - b_1)/c_o, v/c_o^2)``.
    """
    validate_link(link)
    b = torch.as_tensor(thresholds).detach().to(torch.float64).reshape(-1).cpu()
    c = float(torch.as_tensor(noise).detach().reshape(()))
    offsets = tuple(((b - b[0]) / c).tolist())
    return _ordinal_table(offsets, link), float(b[0])
