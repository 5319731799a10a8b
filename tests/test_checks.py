"""The one rule for integers and numbers that every setting is checked by."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roial_torch.checks import SettingError, check_integer, check_number, check_numbers, is_integer, is_number


def test_what_is_an_integer_and_what_is_a_number():
    assert is_integer(3) and is_integer(-1) and is_integer(0)
    for value in (True, False, 2.0, "2", None, np.float64(2.0)):
        assert not is_integer(value), value
    assert is_number(2) and is_number(2.5) and is_number(math.inf) and is_number(math.nan)
    assert not is_number(math.inf, finite=True) and not is_number(math.nan, finite=True)
    for value in (True, "1.0", None, [1.0]):
        assert not is_number(value), value


@pytest.mark.parametrize(
    "value, minimum, optional, message",
    [
        (0, 1, False, "n must be a positive integer, got 0."),
        (True, 1, False, "n must be a positive integer, got True."),
        (-1, 0, False, "n must be a non-negative integer, got -1."),
        (1, 2, False, "n must be an integer >= 2, got 1."),
        (1.5, None, False, "n must be an integer, got 1.5."),
        (0, 1, True, "n must be a positive integer or None, got 0."),
    ],
)
def test_check_integer_names_the_setting_and_the_rule(value, minimum, optional, message):
    with pytest.raises(SettingError) as err:
        check_integer(value, "n", minimum=minimum, optional=optional)
    assert str(err.value) == message and err.value.setting == "n" and isinstance(err.value, ValueError)
    assert err.value.problem == message[2:-1]


def test_check_integer_and_check_number_return_the_value():
    assert check_integer(5, "n", minimum=1) == 5 and check_integer(None, "n", optional=True) is None
    assert check_number(2, "x") == 2.0 and isinstance(check_number(2, "x"), float)
    assert check_number(None, "x", optional=True) is None
    assert check_number(-1.5, "x") == -1.5


@pytest.mark.parametrize(
    "value, positive, optional, message",
    [
        (0.0, True, False, "x must be a finite number > 0, got 0.0."),
        (math.inf, True, False, "x must be a finite number > 0, got inf."),
        (math.nan, False, False, "x must be a finite number, got nan."),
        (True, False, False, "x must be a finite number, got True."),
        ("1", False, True, "x must be a finite number or None, got '1'."),
    ],
)
def test_check_number_refuses_what_is_not_a_finite_number(value, positive, optional, message):
    with pytest.raises(SettingError, match=f"^{message.replace('.', '[.]')}$"):
        check_number(value, "x", positive=positive, optional=optional)


def test_check_numbers_takes_lists_tuples_arrays_and_tensors_of_numbers():
    import torch

    expected = (-0.5, -0.1, 0.3, 0.7)
    given = [
        list(expected), expected, np.array(expected), torch.tensor(expected, dtype=torch.float64),
        [np.float64(v) for v in expected], [np.float32(v) for v in expected], [torch.tensor(v) for v in expected],
    ]
    for value in given:
        got = check_numbers(value, "thresholds", increasing=True)
        assert isinstance(got, tuple) and all(type(v) is float for v in got)
        assert got == pytest.approx(expected, abs=1e-7), value  # float32 holds 7 digits
    assert check_numbers(np.array([1, 2]), "x") == (1.0, 2.0)
    assert check_numbers(np.float32(0.25), "x", scalar=True) == 0.25
    assert check_numbers(torch.tensor(0.25), "x", scalar=True) == 0.25
    assert check_numbers([0.25], "x", scalar=True) == (0.25,)


@pytest.mark.parametrize(
    "value, kwargs, message",
    [
        ("abc", {}, "b must be finite numbers (a list, tuple, array or tensor), got 'abc'."),
        (np.array([[1.0, 2.0]]), {}, "b must be one flat list of finite numbers (a list, tuple, array or tensor of 1 "
                                      "dimension), got 2 dimensions, shape (1, 2): array([[1., 2.]])."),
        ([[0.1, 0.2, 0.3]], {"increasing": True}, "b must be one flat list of finite numbers (a list, tuple, array or "
                                                  "tensor of 1 dimension), got 2 dimensions, shape (1, 3): [[0.1, 0.2, 0.3]]."),
        ([0.1, math.nan], {}, "b must be finite numbers (a list, tuple, array or tensor), got [0.1, nan]."),
        ([True, 1.0], {}, "b must be finite numbers (a list, tuple, array or tensor), got [True, 1.0]."),
        (np.array([True, False]), {}, "b must be finite numbers (a list, tuple, array or tensor), got array([ True, False])."),
        ([], {}, "b must be finite numbers (a list, tuple, array or tensor), got []."),
        ([0.3, 0.1], {"increasing": True}, "b must be strictly increasing, got [0.3, 0.1]."),
        ([0.3, 0.0], {"positive": True}, "b must be finite numbers > 0 (a list, tuple, array or tensor), got [0.3, 0.0]."),
        ([0.3, 0.4], {"length": 3}, "b must have 3 numbers, got 2."),
        (0.3, {}, "b must be finite numbers (a list, tuple, array or tensor), got 0.3."),
        (math.inf, {"scalar": True}, "b must be finite numbers (one, or a list, tuple, array or tensor), got inf."),
    ],
)
def test_check_numbers_names_the_setting_and_what_is_wrong(value, kwargs, message):
    with pytest.raises(SettingError) as err:
        check_numbers(value, "b", **kwargs)
    assert str(err.value) == message and err.value.setting == "b"


def test_check_integer_reads_numpy_scalars_and_zero_dimensional_tensors():
    import torch

    for value in (np.int64(5), np.int32(5), np.array(5), torch.tensor(5)):
        got = check_integer(value, "n", minimum=1)
        assert got == 5 and type(got) is int, value
    for value in (np.bool_(True), torch.tensor(True), np.float64(5.0), torch.tensor(5.0), np.array([5])):
        with pytest.raises(SettingError, match="^n must be an integer, got "):
            check_integer(value, "n")
    with pytest.raises(SettingError, match=r"^n must be a positive integer, got np.int64\(0\)\.$"):
        check_integer(np.int64(0), "n", minimum=1)


def test_check_number_reads_numpy_scalars_and_zero_dimensional_tensors():
    import torch

    assert check_number(np.float32(0.5), "x") == 0.5 and check_number(torch.tensor(0.5), "x", positive=True) == 0.5
    assert check_number(np.array(2.0), "x") == 2.0
    with pytest.raises(SettingError, match=r"^x must be a finite number > 0, got -1\.0\.$"):
        check_number(torch.tensor(-1.0), "x", positive=True)
    with pytest.raises(SettingError):
        check_number(torch.tensor([0.5, 0.6]), "x")  # several numbers are not one
    with pytest.raises(SettingError):
        check_number(np.bool_(True), "x")
