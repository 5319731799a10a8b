"""Fixtures of the server tests (their helpers are in ``served.py``)."""

import pytest


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A folder for the studies of one test module."""
    return tmp_path_factory.mktemp("served")
