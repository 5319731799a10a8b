import math
import os

import pytest
import torch

os.environ.setdefault("MPLBACKEND", "Agg")

from roial_torch.likelihoods import Link  # noqa: E402  (after the backend is chosen)
# The suite's matrices are small: one thread avoids BLAS thread hand-off costs that, on a
# loaded 2-core machine, were measured at several milliseconds per 80x80 Cholesky.
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


class CauchyLink(Link):
    """The standard Cauchy CDF, ``g(z) = 1/2 + atan(z)/pi``: a heavy-tailed link that is not
    log-concave in its tails. Only ``log_cdf`` and ``log_sf`` are given (every other method,
    the interval derivatives and the Gaussian expectation included, is ``Link``'s default).

    In log space in both tails: ``g(z) = atan2(1, -z)/pi`` for ``z < 0`` and
    ``1 - g(z) = atan2(1, z)/pi`` for ``z >= 0``; each branch is fed a safe argument so that
    the branch not taken has a finite gradient.
    """

    def log_cdf(self, z):
        neg = z < 0
        one = torch.ones_like(z)
        zn, zp = torch.where(neg, z, -one), torch.where(neg, one, z)
        lower = torch.log(torch.atan2(one, -zn) / math.pi)
        upper = torch.log1p(-torch.atan2(one, zp) / math.pi)
        return torch.where(neg, lower, upper)

    def log_sf(self, z):  # 1 - g(z) = atan2(1, z) / pi, for the default's upper-half intervals
        return torch.log(torch.atan2(torch.ones_like(z), z) / math.pi)


@pytest.fixture
def make_link():
    """``name -> link``: ``"cauchy"`` gives a :class:`CauchyLink`, other names pass through."""
    return lambda name: CauchyLink() if name == "cauchy" else name
