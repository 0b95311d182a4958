"""Strict test configuration: float64 on, shared fixtures, an independent FE beam."""

import jax

jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402

import mrhs_jax as mj  # noqa: E402


@pytest.fixture(scope="session")
def params():
    return mj.default_params()


@pytest.fixture(scope="session")
def params1():
    return mj.default_params(n_modes=1)
