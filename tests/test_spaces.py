import json
import math

import pytest
import torch

from roial_torch.spaces import (
    BoxSpace,
    FiniteSpace,
    GridSpace,
    Parameter,
    paper_gait_space,
    space_from_dict,
    unit_grid,
)


def test_paper_gait_grid_sizes_and_values():
    space = paper_gait_space()
    assert space.dim == 4 and space.is_finite and space.size == 1750
    assert space.names == ("step length", "step duration", "pelvis roll", "pelvis pitch")
    assert space.units == ("m", "s", "deg", "deg")
    X = space.candidates()
    assert X.shape == (1750, 4) and X.dtype == torch.float64
    torch.testing.assert_close(space.values("step length"), torch.arange(10, dtype=torch.float64) * 0.01 + 0.09)
    torch.testing.assert_close(space.values(1), torch.tensor([0.85, 0.90, 0.95, 1.00, 1.05, 1.10, 1.15], dtype=torch.float64))
    torch.testing.assert_close(space.values("pelvis roll"), torch.tensor([5.5, 6.5, 7.5, 8.5, 9.5], dtype=torch.float64))
    assert [len(X[:, k].unique()) for k in range(4)] == [10, 7, 5, 5]
    assert len({tuple(r) for r in X.tolist()}) == 1750
    torch.testing.assert_close(
        space.bounds, torch.tensor([[0.09, 0.85, 5.5, 10.5], [0.18, 1.15, 9.5, 14.5]], dtype=torch.float64)
    )
    # first parameter varies slowest
    assert X[0].tolist() == pytest.approx([0.09, 0.85, 5.5, 10.5])
    assert X[1].tolist() == pytest.approx([0.09, 0.85, 5.5, 11.5])
    assert X[-1].tolist() == pytest.approx([0.18, 1.15, 9.5, 14.5])


def test_gait_grid_in_a_few_lines_with_steps():
    space = GridSpace(
        [
            Parameter("step length", 0.09, 0.18, step=0.01, units="m"),
            Parameter("step duration", 0.85, 1.15, step=0.05, units="s"),
            Parameter("pelvis roll", 5.5, 9.5, step=1.0, units="deg"),
            Parameter("pelvis pitch", 10.5, 14.5, step=1.0, units="deg"),
        ]
    )
    assert space.size == 1750
    torch.testing.assert_close(space.candidates(), paper_gait_space().candidates())


def test_unit_grid_is_paper_simulation_grid():
    space = unit_grid(3, 20)
    assert space.size == 8000 and space.names == ("x1", "x2", "x3")
    torch.testing.assert_close(space.values(0), torch.linspace(0, 1, 20, dtype=torch.float64))
    torch.testing.assert_close(space.normalize(space.candidates()), space.candidates())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(name="a", lower=1.0, upper=1.0), "lower"),
        (dict(name="a", lower=2.0, upper=1.0), "lower"),
        (dict(name="a", lower=0.0, upper=1.0, num_values=1), "num_values"),
        (dict(name="a", lower=0.0, upper=1.0, num_values=3, step=0.5), "not both"),
        (dict(name="a", lower=0.0, upper=1.0, step=0.3), "does not divide"),
        (dict(name="a", lower=0.0, upper=1.0, step=-0.5), "step"),
        (dict(name="", lower=0.0, upper=1.0), "name"),
        (dict(name="a", lower=0.0, upper=float("inf")), "upper"),
    ],
)
def test_parameter_validation(kwargs, match):
    name = kwargs.pop("name")
    with pytest.raises((ValueError, TypeError), match=match):
        Parameter(name, **kwargs)


def test_parameter_takes_numpy_and_torch_numbers():
    import numpy as np

    given = Parameter("a", np.float32(0.25), torch.tensor(0.5), num_values=np.int64(5))
    assert (type(given.lower), type(given.upper), type(given.num_values)) == (float, float, int)
    assert given == Parameter("a", 0.25, 0.5, num_values=5)  # 0.25 and 0.5 are exact in float32
    assert Parameter("a", torch.tensor(0), 1, num_values=torch.tensor(3)).num_grid_values == 3
    assert unit_grid(np.int64(2), np.int64(3)).size == 9
    with pytest.raises(TypeError, match="num_values must be an integer, got 5.0"):
        Parameter("a", 0.0, 1.0, num_values=5.0)
    with pytest.raises(TypeError, match="lower must be a number, got np.True_"):
        Parameter("a", np.bool_(True), 2.0)


def test_parameter_step_tolerance_and_count():
    p = Parameter("d", 0.85, 1.15, step=0.05)
    assert p.num_grid_values == 7
    with pytest.raises(TypeError, match="num_values"):
        Parameter("n", 0, 1, num_values=2.5)


def test_space_validation_errors():
    with pytest.raises(ValueError, match="unique.*'a'"):
        GridSpace([Parameter("a", 0, 1, num_values=2), Parameter("a", 0, 1, num_values=3)])
    with pytest.raises(ValueError, match="'b' is continuous"):
        GridSpace([Parameter("a", 0, 1, num_values=2), Parameter("b", 0, 1)])
    with pytest.raises(ValueError, match="'a' has grid values"):
        BoxSpace([Parameter("a", 0, 1, num_values=2)])
    with pytest.raises(ValueError, match="at least one"):
        GridSpace([])
    with pytest.raises(ValueError, match="same action"):
        FiniteSpace([[0.0, 1.0], [0.5, 2.0], [0.0, 1.0]], names=["a", "b"])
    with pytest.raises(ValueError, match="2 names"):
        FiniteSpace([[0.0, 1.0, 2.0]], names=["a", "b"])


def test_normalize_round_trip_and_dtype():
    space = paper_gait_space()
    X = space.candidates()
    U = space.normalize(X)
    assert U.min() == 0 and U.max() == 1
    torch.testing.assert_close(space.unnormalize(U), X)
    torch.testing.assert_close(space.normalize(space.bounds), torch.tensor([[0.0] * 4, [1.0] * 4], dtype=torch.float64))
    U32 = space.normalize(X.float())
    assert U32.dtype == torch.float32
    # python lists work, batch shapes are kept
    assert space.normalize([[0.135, 1.0, 7.5, 12.5]]).tolist()[0] == pytest.approx([0.5, 0.5, 0.5, 0.5])
    assert space.unnormalize(torch.rand(2, 3, 4, dtype=torch.float64)).shape == (2, 3, 4)
    with pytest.raises(ValueError, match="4 coordinates"):
        space.normalize(torch.zeros(3))


def test_grid_index_and_contains():
    space = paper_gait_space()
    X = space.candidates()
    assert torch.equal(space.index(X), torch.arange(1750))
    assert space.index(X[1234]) == 1234
    assert space.index([0.12, 1.0, 7.5, 12.5]) == space.index(torch.tensor([0.12 + 1e-12, 1.0, 7.5, 12.5]))
    assert space.contains([0.12, 1.0, 7.5, 12.5]) is True
    assert space.contains([0.125, 1.0, 7.5, 12.5]) is False
    assert space.contains([0.19, 1.0, 7.5, 12.5]) is False
    assert space.contains(torch.stack([X[0], X[0] + 0.001])).tolist() == [True, False]
    with pytest.raises(ValueError, match=r"step length = 0.125 is not one of its values \(0.09, 0.10"):
        space.index([0.125, 1.0, 7.5, 12.5])
    with pytest.raises(ValueError) as e:
        space.index([0.12, 1.0, 7.5, 12.75])
    assert "pelvis pitch" in str(e.value) and "step length =" not in str(e.value).split(":")[1]


def test_sample_finite_and_box():
    space = paper_gait_space()
    S = space.sample(500, generator=3)
    assert S.shape == (500, 4) and S.dtype == torch.float64
    idx = space.index(S)
    assert len(idx.unique()) == 500
    torch.testing.assert_close(S, space.sample(500, generator=3))
    assert not torch.equal(S, space.sample(500, generator=4))
    assert len(space.index(space.sample(1750, generator=0)).unique()) == 1750
    with pytest.raises(ValueError, match="1751"):
        space.sample(1751)

    box = BoxSpace([Parameter("force", 10.0, 30.0, units="N"), Parameter("t", 0.0, 1.0, units="s")])
    B = box.sample(20000, generator=torch.Generator().manual_seed(0))
    assert bool(box.contains(B).all())
    assert B[:, 0].mean().item() == pytest.approx(20.0, abs=0.2)
    assert B[:, 1].var().item() == pytest.approx(1 / 12, abs=0.005)


def test_box_space_has_no_candidates_or_index():
    box = BoxSpace([Parameter("force", 10.0, 30.0, units="N")])
    assert not box.is_finite and box.size is None
    with pytest.raises(TypeError, match="continuous"):
        box.candidates()
    with pytest.raises(TypeError, match="continuous"):
        box.index([15.0])
    assert box.contains([30.0]) and not box.contains([30.5])
    torch.testing.assert_close(box.normalize([[20.0]]), torch.tensor([[0.5]], dtype=torch.float64))


def test_format():
    space = paper_gait_space()
    assert space.format([0.12, 1.0, 7.5, 12.5]) == (
        "step length = 0.12 m, step duration = 1.00 s, pelvis roll = 7.5 deg, pelvis pitch = 12.5 deg"
    )
    assert unit_grid(2, 3).format([0.5, 1.0]) == "x1 = 0.5, x2 = 1.0"
    box = BoxSpace([Parameter("force", 10.0, 30.0, units="N")])
    assert box.format([12.3456]) == "force = 12.3 N"
    fs = FiniteSpace([[0.1, 2.0], [0.25, 3.0]], names=["a", "b"], units=["m", ""])
    assert fs.format([0.1, 2.0]) == "a = 0.10 m, b = 2"


def test_finite_space():
    pts = [[0.1, 1.0], [0.2, 0.9], [0.3, 0.9]]
    fs = FiniteSpace(pts, names=["length", "duration"], units=["m", "s"])
    assert fs.size == 3 and fs.dim == 2
    torch.testing.assert_close(fs.bounds, torch.tensor([[0.1, 0.9], [0.3, 1.0]], dtype=torch.float64))
    assert fs.index([0.2, 0.9]) == 1
    assert fs.index(torch.tensor([[0.3, 0.9], [0.1, 1.0]])).tolist() == [2, 0]
    assert not fs.contains([0.2, 1.0])
    with pytest.raises(ValueError, match="length = 0.2, duration = 1.*not in the FiniteSpace"):
        fs.index([0.2, 1.0])
    assert sorted(fs.index(fs.sample(3, generator=0)).tolist()) == [0, 1, 2]
    flat = FiniteSpace([[1.0, 5.0], [2.0, 5.0]], names=["a", "b"])
    torch.testing.assert_close(flat.normalize([[2.0, 5.0]]), torch.tensor([[1.0, 0.5]], dtype=torch.float64))


@pytest.mark.parametrize(
    "space",
    [
        paper_gait_space(),
        GridSpace([Parameter("a", 0, 1, step=0.25, units="m")]),
        BoxSpace([Parameter("force", 10.0, 30.0, units="N"), Parameter("t", 0, 1)]),
        FiniteSpace([[0.1, 1.0], [0.2, 0.9]], names=["l", "d"], units=["m", "s"]),
        FiniteSpace([[0.1], [0.2]], names=["l"], bounds=[[0.0], [1.0]]),
    ],
)
def test_dict_round_trip(space):
    d = json.loads(json.dumps(space.to_dict()))
    back = space_from_dict(d)
    assert back == space and type(back) is type(space)
    torch.testing.assert_close(back.bounds, space.bounds)
    if space.is_finite:
        torch.testing.assert_close(back.candidates(), space.candidates())


def test_space_from_dict_errors():
    with pytest.raises(ValueError, match="Unknown space type 'lattice'"):
        space_from_dict({"type": "lattice"})
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['steps'\]"):
        space_from_dict({"type": "grid", "parameters": [{"name": "a", "lower": 0, "upper": 1, "steps": 3}]})
    with pytest.raises(ValueError, match="missing key"):
        space_from_dict({"type": "grid", "parameters": [{"name": "a", "upper": 1, "num_values": 3}]})
    with pytest.raises(ValueError, match="non-empty list"):
        space_from_dict({"type": "box", "parameters": []})
    assert math.isclose(space_from_dict(paper_gait_space().to_dict()).bounds[1, 0].item(), 0.18)


@pytest.mark.parametrize(
    "space", [paper_gait_space(), unit_grid(3, 20), GridSpace([Parameter("a", -1.0, 2.0, step=0.5),
                                                               Parameter("b", 10.0, 11.0, num_values=3)])],
)
def test_grid_candidates_at_equals_the_listed_candidates(space):
    """Index ranges and arbitrary indices map to exactly the rows of candidates() (no tolerance)."""
    X = space.candidates()
    N = space.size
    for start, stop in ((0, N), (0, 1), (N - 1, N), (N // 3, min(N, N // 3 + 37)), (5, 5)):
        assert torch.equal(space.candidates_at(range(start, stop)), X[start:stop])
        assert torch.equal(space.candidates_at(torch.arange(start, stop)), X[start:stop])
    g = torch.Generator().manual_seed(3)
    idx = torch.randint(N, (500,), generator=g)
    assert torch.equal(space.candidates_at(idx), X[idx])
    assert torch.equal(space.candidates_at(idx.tolist()), X[idx])
    assert space.candidates_at([]).shape == (0, space.dim)
    # normalised blocks equal the normalised list row for row (what the loop scores)
    assert torch.equal(space.normalize(space.candidates_at(range(7, min(N, 900)))), space.normalize(X)[7:900])
    # the inverse of index()
    assert torch.equal(space.index(space.candidates_at(idx)), idx)


def test_a_huge_grid_maps_indices_without_listing_its_actions(monkeypatch):
    space = unit_grid(6, 10)  # 10^6 actions
    monkeypatch.setattr(GridSpace, "candidates", lambda self: pytest.fail("the grid was listed"))
    idx = torch.tensor([0, 1, 10, 999_999, 123_456])
    X = space.candidates_at(idx)
    expected = torch.tensor([[int(c) / 9 for c in f"{i:06d}"] for i in idx.tolist()], dtype=torch.float64)
    torch.testing.assert_close(X, expected, rtol=0, atol=1e-11)  # grid values keep 12 digits
    assert torch.equal(space.index(X), idx)


def test_candidates_at_errors_and_finite_spaces():
    grid = unit_grid(2, 3)
    with pytest.raises(IndexError, match="index 9 is outside the GridSpace's 0 .. 8"):
        grid.candidates_at([0, 9])
    with pytest.raises(IndexError, match="index -1"):
        grid.candidates_at(torch.tensor([-1]))
    with pytest.raises(TypeError, match="integers"):
        grid.candidates_at(torch.tensor([0.0, 1.0]))
    with pytest.raises(TypeError, match="integers"):
        grid.candidates_at(torch.tensor([True, False]))
    with pytest.raises(ValueError, match="one-dimensional"):
        grid.candidates_at(torch.zeros(2, 2, dtype=torch.long))
    with pytest.raises(TypeError, match="continuous"):
        BoxSpace([Parameter("a", 0.0, 1.0)]).candidates_at([0])
    finite = FiniteSpace([[0.1, 1.0], [0.2, 0.9], [0.3, 0.5]], names=["a", "b"])
    assert torch.equal(finite.candidates_at(range(1, 3)), finite.candidates()[1:3])
    assert torch.equal(finite.candidates_at(torch.tensor([2, 0])), finite.candidates()[[2, 0]])
    with pytest.raises(IndexError, match="FiniteSpace's 0 .. 2"):
        finite.candidates_at([3])
