"""Fault row 27 (issue 13): one vehicle of a flying fleet loses its link to the router.

The fleet of tests/integration/test_fleet.py (the secured ``companion router``, two
simulators and two services, all Zenoh clients with their own credentials, one ground
session), with quad1's service connected through a TCP relay
(:class:`tests.integration.fleet_rig.LinkProxy`). While quad2 flies the eight, the relay
stops relaying for :data:`CUT_S` with its sockets left open: a radio out of range, no TCP
reset, so Zenoh itself notices nothing before its 10 s lease and the service sees only what
stops arriving. quad1's mocap comes through the router too, so the cut takes its mocap, its
commands and its telemetry at once, and quad1 must follow its own mocap-loss rules
(companion.service.safety: hold on the estimate after ``mocap_hold_after_s``, PX4 Land
after ``mocap_land_after_s``), with nobody on the ground able to reach it. quad2 must fly on
as if nothing happened: its telemetry keeps arriving, its task and PX4 mode do not change,
its tracking error stays what it was.

The figures: quad2's largest tracking error during the cut (against its own just before),
and quad1's reaction times by its own clock (its events, read once the link is back; the
Zenoh session survives a cut shorter than the lease).
"""

from __future__ import annotations

import itertools
import time
from pathlib import Path

import numpy as np
import pytest

from companion.service.config import load_service_config
from companion.service.director.flying import PATH_LEAD_S
from sim.harness import Flight, wait_for
from tests.faults.conftest import Row
from tests.faults.fault_tools import Recorder, event_after, modes_since
from tests.integration import fleet_rig as fr

pytestmark = [pytest.mark.timeout(150)]

SAFETY = load_service_config().safety
CUT_S = 3.0  # > mocap_land_after_s (2 s): the cut vehicle holds, then lands
BASELINE_S = 1.5


def task_kind(f: Flight) -> str:
    return str(((f.client.last() or {}).get("task") or {}).get("kind", ""))


def telemetry_gaps(f: Flight, n0: int, t_from: float, t_to: float) -> float:
    """The longest silence in ``f``'s telemetry at the ground within [t_from, t_to] (s),
    by the service's own stamps, from message ``n0`` on."""
    ts = sorted(float(m["t_s"]) for m in f.client.telemetry[n0:] if t_from <= m["t_s"] <= t_to)
    edges = [t_from, *ts, t_to]
    return max(b - a for a, b in itertools.pairwise(edges))


@pytest.mark.fault_row(27, "one vehicle of a flying fleet loses its router link", unit="m; s")
def test_row27_cut_vehicle_lands_on_its_own_rules_the_other_flies_on(
    tmp_path: Path, row: Row
) -> None:
    with fr.fleet(tmp_path, behind_proxy=("quad1",)) as fleet:
        cut, other = fleet.flights["quad1"], fleet.flights["quad2"]
        proxy = fleet.proxies["quad1"]
        fr.fly_all_up([cut, other])
        assert other.client.cmd("path name=figure8 speed=1.2 duration=12")["accepted"]
        assert wait_for(lambda: task_kind(other) == "path", 15.0, 0.05), other.log_tail()
        time.sleep(PATH_LEAD_S + 0.5)  # onto the eight
        with Recorder(cut) as rc, Recorder(other) as ro:
            n_other = fr.commands_served(other)
            n_tm = len(other.client.telemetry)
            time.sleep(BASELINE_S)
            t_cut = proxy.cut()
            while time.monotonic() < t_cut + CUT_S:  # the other vehicle, as the ground sees it
                assert task_kind(other) == "path", other.log_tail()
                time.sleep(0.05)
            t_back = proxy.restore()
            landed = wait_for(lambda: (s := cut.sim.status())["landed"] and not s["armed"], 20.0)
        # quad1, by its own clock (events), now that its link is back
        t_hold = event_after(cut, t_cut, "-> suspended")
        t_land = event_after(cut, t_cut, "-> px4_land")
        px4 = modes_since(cut, t_cut - 0.5)
        t_px4_land = next((t - t_cut for t, m, _ in px4 if m == "Land"), None)
        cut_stale = [
            float(m["t_s"]) - t_cut
            for m in cut.client.telemetry
            if float(m["t_s"]) >= t_cut and "mocap_stale" in m["safety"]["flags"]
        ]
        # quad2, during the cut and just before it
        err_cut = ro.tracking_errors(t_cut, t_back)
        err_base = ro.tracking_errors(t_cut - BASELINE_S, t_cut)
        gap_s = telemetry_gaps(other, n_tm, t_cut, t_back)
        other_modes = [m for _, m, _ in ro.modes()]
        other_served = fr.commands_served(other) - n_other
        drift_cut_m = float(np.linalg.norm((rc.truth[-1].p_enu_m - rc.truth_at(t_cut))[:2]))
        row.figure(
            {
                "other_max_error_m": float(err_cut.max()),
                "cut_hold_s": t_hold,
                "cut_px4_land_s": t_land,
            },
            other_baseline_max_error_m=float(err_base.max()),
            other_telemetry_max_gap_s=gap_s,
            other_px4_modes=sorted(set(other_modes)),
            cut_s=CUT_S,
            cut_px4_mode_log=[(round(t - t_cut, 3), m, a) for t, m, a in px4],
            cut_first_stale_flag_s=cut_stale[0] if cut_stale else None,
            cut_touchdown_drift_m=drift_cut_m,
            cut_track_enu_m=[
                (round(x.t_s - t_cut, 2), *np.round(x.p_enu_m, 3).tolist())
                for x in rc.truth[:: max(1, len(rc.truth) // 60)]
                if x.t_s >= t_cut - 0.5
            ],
        )
        # the cut vehicle followed its own rules, unreachable from the ground
        assert t_hold is not None and t_land is not None, cut.events()[-10:]
        assert SAFETY.mocap_hold_after_s - 0.05 <= t_hold <= SAFETY.mocap_hold_after_s + 0.4
        assert SAFETY.mocap_land_after_s - 0.05 <= t_land <= SAFETY.mocap_land_after_s + 0.5
        assert t_land < CUT_S, "the link came back before the land rule could act"
        assert t_px4_land is not None and t_px4_land >= t_land - 0.05, px4
        assert landed, (cut.sim.status(), cut.log_tail())
        assert drift_cut_m < 0.5, drift_cut_m
        # the other flew on: telemetry flowing, same task and mode, the same tracking
        assert gap_s < 0.5, gap_s
        assert set(other_modes) == {"Offboard"}, ro.modes()
        assert other.client.state() == "flying"
        assert other_served == 0, other_served  # nothing reached it
        assert float(err_cut.max()) < float(err_base.max()) + 0.1, (err_cut.max(), err_base)
        assert other.client.cmd("land")["accepted"]
        st = wait_for(lambda: (s := other.sim.status())["landed"] and not s["armed"], 20.0)
        assert st, other.log_tail()
