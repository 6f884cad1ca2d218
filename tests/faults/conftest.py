"""The fault matrix of issue 6: every test here flies the real stack (service + MAVSDK +
Zenoh + ``sim.autopilot`` + JSBSim), injects one fault and asserts the safe behaviour.

A test names its row with ``@pytest.mark.fault_row(id, "fault", unit="...")`` and records
the row's figure with the ``row`` fixture (``row.figure(0.12)`` or a dict of named
figures). When ``$FAULTS_RESULTS`` names a file, each test's outcome and figure is appended
to it as one JSON line (``python -m benchmarks.faults`` reads it); at the end of a run the
figures are printed as a table.

Rows that fly through their fault (the vehicle stays in the air) share one flight for the
session (``airborne``; they run first, see tests/conftest.py); rows that end the flight
(land, kill, failsafe) build their own stack, after the shared one is stopped.

Rows that involve the PX4 link run on both links (issue 24, :data:`fault_tools.LINKS`):
a shared-flight row with ``@pytest.mark.parametrize("airborne", LINKS, indirect=True)``
(one shared flight per link, never two at once), a row with its own stack with
``@pytest.mark.parametrize("px4_link", LINKS)`` passed to ``FlightStack.make``. The
results name the link of each row (``"link"``).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest

from sim.harness import Flight
from tests.faults.fault_tools import LINKS, SharedFlight

RESULTS_ENV = "FAULTS_RESULTS"


@dataclass
class Row:
    """The figure a fault-matrix test records for its row."""

    id: int
    fault: str
    unit: str
    figure_value: Any = None
    details: dict[str, Any] = field(default_factory=dict)

    def figure(self, value: Any, **details: Any) -> None:
        """The row's figure (a number, or a dict of named numbers); ``details`` are kept
        beside it (counts, timelines) for the benchmark's JSON."""
        self.figure_value = _jsonable(value)
        self.details.update({k: _jsonable(v) for k, v in details.items()})


def _jsonable(v: Any) -> Any:
    if isinstance(v, float):
        return round(v, 4) if math.isfinite(v) else None
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if hasattr(v, "item"):  # numpy scalar
        return _jsonable(v.item())
    return v


_ROWS_KEY = pytest.StashKey[Row]()
_REPORTED: list[dict[str, Any]] = []


@pytest.fixture
def row(request: pytest.FixtureRequest) -> Row:
    m = request.node.get_closest_marker("fault_row")
    if m is None:
        raise pytest.UsageError(f"{request.node.nodeid} uses `row` without a fault_row marker")
    r = Row(int(m.args[0]), str(m.args[1]), str(m.kwargs.get("unit", "")))
    request.node.stash[_ROWS_KEY] = r
    return r


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("fault_row") is not None:
            item.add_marker(pytest.mark.faults)
            item.add_marker(pytest.mark.integration)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Any:
    report = yield
    m = item.get_closest_marker("fault_row")
    if m is None:
        return report
    done = report.when == "call" or (report.when == "setup" and not report.passed)
    if not done:
        return report
    r = item.stash.get(_ROWS_KEY, None)
    rec = {
        "id": int(m.args[0]),
        "fault": str(m.args[1]),
        "link": item_link(item),
        "test": item.nodeid,
        "passed": bool(report.passed),
        "figure": None if r is None else r.figure_value,
        "unit": str(m.kwargs.get("unit", "")),
        "details": {} if r is None else r.details,
    }
    if not report.passed:
        rec["error"] = str(report.longrepr).splitlines()[-1][:300] if report.longrepr else ""
    _REPORTED.append(rec)
    path = os.environ.get(RESULTS_ENV)
    if path:
        with open(path, "a") as fh:
            fh.write(json.dumps(rec) + "\n")
    return report


def item_link(item: pytest.Item) -> str:
    """The PX4 link a test flies: its ``airborne`` or ``px4_link`` parameter, else MAVLink."""
    params = getattr(getattr(item, "callspec", None), "params", {})
    link = params.get("airborne", params.get("px4_link", "mavlink"))
    return str(link) if link in LINKS else "mavlink"


def pytest_terminal_summary(terminalreporter: Any) -> None:
    if not _REPORTED:
        return
    tr = terminalreporter
    tr.section("fault matrix")
    for rec in sorted(_REPORTED, key=lambda r: (r["id"], r["test"])):
        name = rec["test"].rsplit("::", 1)[-1]
        ok = "pass" if rec["passed"] else "FAIL"
        fig = json.dumps(rec["figure"])
        tr.write_line(f"{rec['id']:>3} {ok}  {fig} {rec['unit']}  ({name}, {rec['link']})")


# --- stacks ------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def shared_flights(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, SharedFlight]]:
    """One flight per PX4 link for every fly-through row of the session: tests/conftest.py
    runs the tests that use ``airborne`` first (those of one link together), and closes
    these flights before any other real-time test, so that one never hovers beside another
    stack (two stacks on two cores measure each other: row 19's CPU stress once flew with a
    shared flight hovering beside it)."""
    base = tmp_path_factory.mktemp("shared")
    flights = {link: SharedFlight(base, link) for link in LINKS}
    try:
        yield flights
    finally:
        for sf in flights.values():
            sf.close()


@pytest.fixture
def airborne(
    request: pytest.FixtureRequest, shared_flights: dict[str, SharedFlight]
) -> Iterator[Flight]:
    """The session's shared flight of the PX4 link the test asks for (``indirect``
    parameter; MAVLink when it does not), hovering 1 m up in offboard (paper controller,
    rates); faults are cleared and the vehicle re-centred after the test."""
    shared_flight = shared_flights[getattr(request, "param", "mavlink")]
    f = shared_flight.get()
    try:
        yield f
    finally:
        try:
            f.sim.call("mocap_clear")
            f.sim.call("clear_faults")
        except Exception:
            shared_flight.close()
