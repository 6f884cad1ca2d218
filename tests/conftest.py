"""Shared fixtures: the shipped vehicle model and gain sets, and the full-stack builder."""

from __future__ import annotations

import os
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


# --- two workers in `make test` (pytest -n 2 --dist loadgroup) -----------------------------------
#
# The real-time tests (a simulator, a service, Zenoh and MAVSDK flying in wall-clock time:
# tests/integration, tests/faults, the soak among them) run one after another on one worker, as
# they always did: two flights side by side on this 2-core machine measure each other (with a
# soak beside the fleet test, three stacks' SCHED_FIFO processes starved each other and
# flights failed). Everything else (unit tests, the CPU-bound lockstep flights) runs on the
# other worker at the lowest CPU priority, so it only takes the CPU the flights leave idle
# and never delays a simulator or a service.

REALTIME_DIRS = ("integration", "faults")
LOWEST_NICE = 19


def _group(item: pytest.Item) -> str | None:
    path = Path(str(item.path))
    if path.parent.name in REALTIME_DIRS or "integration" in item.keywords:
        return "realtime"
    return None


#: the fixture of the fault matrix's shared flight (tests/faults/conftest.py)
SHARED_FLIGHT_FIXTURE = "airborne"


def _shares_the_flight(item: pytest.Item) -> bool:
    return SHARED_FLIGHT_FIXTURE in getattr(item, "fixturenames", ())


def _link_of(item: pytest.Item) -> str:
    params = getattr(getattr(item, "callspec", None), "params", {})
    return str(params.get(SHARED_FLIGHT_FIXTURE, "mavlink"))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # the fly-through rows first (in their order), on one shared flight, stopped before the
    # first test with a stack of its own: built once, not once per module, and never
    # flying beside another stack
    # (the rows of one PX4 link together: the shared flight of each link is built once)
    items.sort(key=lambda it: (not _shares_the_flight(it), _link_of(it)))  # stable
    for item in items:
        group = _group(item)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))


@pytest.fixture(autouse=True)
def _one_stack_at_a_time(request: pytest.FixtureRequest) -> None:
    """Before a real-time test that does not fly the shared flight, stop the shared
    flight (if any): one stack at a time on this machine."""
    if _group(request.node) is None or _shares_the_flight(request.node):
        return
    from tests.faults.fault_tools import close_shared_flights

    close_shared_flights()


@pytest.fixture(autouse=True)
def _background_priority(request: pytest.FixtureRequest) -> Iterator[None]:
    """Under xdist, a test that is not real-time runs at nice 19 (its child processes too),
    and the worker's priority is restored afterwards; where it cannot be restored (an
    unprivileged user cannot lower nice again) nothing is changed."""
    if not os.environ.get("PYTEST_XDIST_WORKER") or _group(request.node) is not None:
        yield
        return
    before = os.getpriority(os.PRIO_PROCESS, 0)
    if before >= LOWEST_NICE or os.geteuid() != 0:
        yield
        return
    os.setpriority(os.PRIO_PROCESS, 0, LOWEST_NICE)
    try:
        yield
    finally:
        os.setpriority(os.PRIO_PROCESS, 0, before)
