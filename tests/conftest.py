"""Shared fixtures: a real loopback Zenoh hub per test that needs one."""

from __future__ import annotations

import pytest
import zenoh

from bus_sim.zenoh_config import endpoint, free_port, hub_config


@pytest.fixture
def hub():
    """A router-mode session on an ephemeral loopback port; yields its endpoint."""
    port = free_port()
    session = zenoh.open(hub_config(port))
    try:
        yield endpoint(port)
    finally:
        session.close()
