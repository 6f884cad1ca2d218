"""Shared fixtures: the shipped vehicle model and gain sets, and the full-stack builder."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from companion.config import GainSet, VehicleParams, load_gains, load_vehicle
from sim.harness import FlightStack


@pytest.fixture(scope="session")
def vehicle() -> VehicleParams:
    return load_vehicle("quadro_xl")


@pytest.fixture(scope="session")
def gains() -> GainSet:
    return load_gains("default")


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[FlightStack]:
    """Builds full stacks (simulator, service, client: :class:`sim.harness.FlightStack`)
    on the test's own ports; everything they started ends with the test."""
    st = FlightStack(tmp_path)
    try:
        yield st
    finally:
        st.close()
