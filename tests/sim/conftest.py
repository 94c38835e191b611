"""Fixtures for sim_link link tests; the process helpers live in tests/helpers/simproc.py."""

import pytest

from tests.helpers.simproc import SimProc


@pytest.fixture
def sim_factory():
    """Start sim_link processes; every one is killed at the end of the test."""
    procs = []

    def start(*args, **kwargs) -> SimProc:
        p = SimProc(*args, **kwargs)
        procs.append(p)
        return p

    yield start
    for p in procs:
        p.__exit__(None, None, None)
