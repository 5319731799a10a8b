import pytest
import torch

from roial_torch.presets import PAPER_SIMULATION
from roial_torch.simulation import BENCHMARKS, get_benchmark
from roial_torch.simulation.benchmarks import register_benchmark


def test_builtin_benchmarks_are_the_papers_settings():
    assert {"paper-3d", "hartmann3", "illustration-1d"} <= set(BENCHMARKS)
    b = get_benchmark("paper-3d")
    assert b.space.size == 8000 and b.preset is PAPER_SIMULATION and b.num_categories == 5
    assert (b.ordinal_noise, b.preference_noise) == (0.1, 0.02)
    f = b.function(0)
    assert f.lengthscale.tolist() == [0.15] * 3
    assert get_benchmark("illustration-1d").space.size == 200
    assert get_benchmark("illustration-1d").preset.roi_lambda == 0.5


def test_function_k_is_pinned():
    # Function k is seeded by the benchmark's name and k: these values must not change between
    # machines or versions (a changed value silently changes every published result).
    x = torch.full((1, 3), 0.5, dtype=torch.float64)
    assert get_benchmark("paper-3d").function(0)(x).item() == pytest.approx(-0.575618575795649, abs=1e-12)
    assert get_benchmark("hartmann3").function(0)(x).item() == pytest.approx(0.16258291198429303, abs=1e-12)
    x1 = torch.full((1, 1), 0.5, dtype=torch.float64)
    assert get_benchmark("illustration-1d").function(0)(x1).item() == pytest.approx(-0.7307560731477585, abs=1e-12)
    f0, f1 = get_benchmark("paper-3d").function(0), get_benchmark("paper-3d").function(1)
    assert f0(x).item() != f1(x).item()


def test_user_thresholds_are_the_papers_fractions_of_the_range_on_the_grid():
    b = get_benchmark("paper-3d")
    u = b.function(3)(b.space.normalize(b.space.candidates()))
    lo, hi = u.min().item(), u.max().item()
    user = b.user(3, seed=1, ordinal_noise=0.0)
    assert user.thresholds.tolist() == pytest.approx([lo + q * (hi - lo) for q in (0.33, 0.53, 0.68, 0.81)])
    assert user.ordinal_noise == 0.0 and user.preference_noise == 0.02


def test_function_indices_and_lookup_errors():
    with pytest.raises(ValueError, match="has 1 function"):
        get_benchmark("hartmann3").function(1)
    with pytest.raises(ValueError, match=">= 0"):
        get_benchmark("paper-3d").function(-1)
    with pytest.raises(ValueError, match="unknown benchmark 'nope'.*paper-3d"):
        get_benchmark("nope")
    with pytest.raises(ValueError, match="cannot load"):
        get_benchmark("no.such.module:thing")
    with pytest.raises(ValueError, match="not a Benchmark"):
        get_benchmark("roial_torch.presets:PAPER_SIMULATION")
    with pytest.raises(ValueError, match="exists already"):
        register_benchmark(get_benchmark("paper-3d"))


def test_user_defined_benchmark_by_module_attr():
    from tests.extension_benchmarks import TINY

    assert get_benchmark("tests.extension_benchmarks:TINY") is TINY
    assert get_benchmark("tests.extension_benchmarks:make_tiny") is TINY
    assert TINY.evaluation_actions().shape == (25, 1)
    assert TINY.function(2)(torch.tensor([[0.8]], dtype=torch.float64)).item() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="has 3 function"):
        TINY.function(3)
