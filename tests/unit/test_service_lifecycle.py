"""The offboard lifecycle state machine (companion.service.lifecycle)."""

from __future__ import annotations

import pytest

from companion.service.lifecycle import (
    ACCEPTS,
    ARMED,
    CONTROLLING,
    OFFBOARD,
    STREAMING,
    TRANSITIONS,
    IllegalTransition,
    Lifecycle,
    State,
    Transition,
    accepts,
)

pytestmark = pytest.mark.unit

S = State
NOMINAL_FLIGHT = [
    S.WAITING,
    S.READY,
    S.ARMING,
    S.PRESTREAM,
    S.STARTING,
    S.TAKEOFF,
    S.FLYING,
    S.LANDING,
    S.TOUCHDOWN,
    S.WAITING,
]


def test_nominal_flight_is_a_legal_path_and_is_recorded() -> None:
    seen: list[Transition] = []
    lc = Lifecycle(on_change=seen.append)
    for i, st in enumerate(NOMINAL_FLIGHT):
        assert lc.go(st, float(i), f"step {i}")
    assert lc.state is S.WAITING
    assert [t.new for t in seen] == NOMINAL_FLIGHT
    assert [t.old for t in seen] == [S.DISCONNECTED, *NOMINAL_FLIGHT[:-1]]
    assert lc.since_s == float(len(NOMINAL_FLIGHT) - 1)
    assert lc.time_in_state(20.0) == 20.0 - lc.since_s


def test_going_to_the_same_state_is_a_no_op() -> None:
    seen: list[Transition] = []
    lc = Lifecycle(S.READY, on_change=seen.append)
    assert not lc.go(S.READY, 1.0)
    assert seen == [] and lc.since_s == 0.0


@pytest.mark.parametrize(
    ("old", "new"),
    [
        (S.READY, S.TAKEOFF),  # skipping arm, prestream and offboard start
        (S.WAITING, S.FLYING),
        (S.VEHICLE_FAILSAFE, S.FLYING),  # never re-engage offboard after a PX4 failsafe
        (S.VEHICLE_FAILSAFE, S.STARTING),
        (S.PX4_HOLD, S.FLYING),
        (S.PX4_LAND, S.STARTING),
        (S.EXTERNAL, S.FLYING),  # a take-over goes through prestream
        (S.KILLED, S.READY),
    ],
)
def test_unsafe_shortcuts_are_illegal(old: State, new: State) -> None:
    lc = Lifecycle(old)
    with pytest.raises(IllegalTransition):
        lc.go(new, 1.0)
    assert lc.state is old


def test_no_state_outside_streaming_leads_back_into_offboard_directly() -> None:
    # offboard is entered only through STARTING, which only PRESTREAM reaches, which only
    # an accepted takeoff (ARMING) or a hover take-over (EXTERNAL) reaches
    for old, news in TRANSITIONS.items():
        for new in news & OFFBOARD:
            assert old in STREAMING, (old, new)
    assert {old for old, news in TRANSITIONS.items() if S.STARTING in news} == {S.PRESTREAM}
    assert {old for old, news in TRANSITIONS.items() if S.PRESTREAM in news} == {
        S.ARMING,
        S.EXTERNAL,
    }


def test_every_armed_state_can_reach_a_safe_end() -> None:
    # from every armed state there is a way to PX4 Land or a disarm (WAITING) or a kill
    for st in ARMED:
        assert TRANSITIONS[st] & {S.PX4_LAND, S.WAITING, S.KILLED}, st


def test_state_sets_are_consistent() -> None:
    assert CONTROLLING <= OFFBOARD <= STREAMING <= ARMED
    assert set(TRANSITIONS) == set(State)


@pytest.mark.parametrize(
    ("verb", "state", "ok"),
    [
        ("takeoff", S.READY, True),
        ("takeoff", S.WAITING, False),
        ("takeoff", S.FLYING, False),
        ("goto", S.FLYING, True),
        ("goto", S.READY, False),
        ("goto", S.TAKEOFF, True),
        ("goto", S.SUSPENDED, False),
        ("path", S.FLYING, True),
        ("path", S.LANDING, False),
        ("hover", S.EXTERNAL, True),
        ("hover", S.VEHICLE_FAILSAFE, False),
        ("land", S.FLYING, True),
        ("land", S.VEHICLE_FAILSAFE, True),
        ("land", S.READY, False),
        ("abort", S.FLYING, True),
        ("abort", S.EXTERNAL, True),
        ("abort", S.READY, False),
        ("kill", S.READY, True),
        ("kill", S.DISCONNECTED, False),
    ],
)
def test_accepts_follows_the_documented_table(verb: str, state: State, ok: bool) -> None:
    got, why = accepts(verb, state)
    assert got is ok
    assert (why == "") is ok


def test_rejection_reasons_name_the_state_and_help() -> None:
    ok, why = accepts("takeoff", S.FLYING)
    assert not ok and "already armed" in why
    ok, why = accepts("goto", S.VEHICLE_FAILSAFE)
    assert not ok and "vehicle_failsafe" in why and "re-engage" in why
    ok, why = accepts("fly-away", S.READY)
    assert not ok and "unknown command" in why
    assert set(ACCEPTS) >= {"takeoff", "goto", "hover", "path", "land", "abort", "kill"}
