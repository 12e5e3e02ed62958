"""Shared fixtures: the Dr.Jit backend is chosen once per session (as the CLI does), and each
test gets the array types it asks for. Float64 arrays make finite differences meaningful."""

import numpy as np
import pytest


@pytest.fixture(scope="session", autouse=True)
def backend():
    from bumpfit._base.backend import init
    return init("cpu")


@pytest.fixture
def T():
    from bumpfit._base.backend import array_namespace
    return array_namespace(double=False)


@pytest.fixture
def T64():
    from bumpfit._base.backend import array_namespace
    return array_namespace(double=True)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
