"""Shared fixtures: the shipped vehicle model and gain sets."""

from __future__ import annotations

import pytest

from companion.config import GainSet, VehicleParams, load_gains, load_vehicle


@pytest.fixture(scope="session")
def vehicle() -> VehicleParams:
    return load_vehicle("quadro_xl")


@pytest.fixture(scope="session")
def gains() -> GainSet:
    return load_gains("default")
