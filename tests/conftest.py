"""Shared fixtures: a private network cache per test session, and the real lab-grid network."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def cosim_cache(tmp_path_factory):
    """Point COSIM_CACHE at a fresh folder, so a stale user cache can never hide a broken build."""
    folder = tmp_path_factory.mktemp("cosim-cache")
    old = os.environ.get("COSIM_CACHE")
    os.environ["COSIM_CACHE"] = str(folder)
    yield folder
    if old is None:
        os.environ.pop("COSIM_CACHE", None)
    else:
        os.environ["COSIM_CACHE"] = old


@pytest.fixture(scope="session")
def lab_net(cosim_cache):
    from cosim.cache import resolve_network
    from cosim.network import load_network

    return load_network(resolve_network("lab_grid"))
