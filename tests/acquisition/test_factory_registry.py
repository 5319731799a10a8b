"""The built-in acquisition names are declared once (vocabulary) and built once (factory)."""

import pytest

from roial_torch.acquisition.factory import BUILTIN, builtin_registry, resolve_acquisition
from roial_torch.vocabulary import ACQUISITION_NAMES


def test_the_factory_builds_exactly_the_names_of_the_vocabulary_in_its_order():
    assert tuple(BUILTIN) == ACQUISITION_NAMES
    for name in ACQUISITION_NAMES:
        assert resolve_acquisition(name).name == name


def test_a_registry_that_diverges_from_the_names_is_refused_naming_both_sides():
    entry = BUILTIN["roial"]
    with pytest.raises(ValueError, match=r"\['b'\] have no factory, \[\] are not"):
        builtin_registry(("a", "b"), {"a": entry})
    with pytest.raises(ValueError, match=r"\[\] have no factory, \['c'\] are not in ACQUISITION_NAMES"):
        builtin_registry(("a",), {"a": entry, "c": entry})
    assert list(builtin_registry(("b", "a"), {"a": entry, "b": entry})) == ["b", "a"]
