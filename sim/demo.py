"""``make demo``: the default mission, flown by the real service in the simulator.

    .venv/bin/python -m sim.demo [--out reports/demo] [--controller paper] [--path rates]

Starts ``python -m sim run`` (JSBSim + PX4-like autopilot + Zenoh mocap) and
``companion run`` (the service, over MAVSDK and Zenoh, exactly as on a vehicle), then
commands over Zenoh: take-off -> hover -> figure-eight at 1.2 m/s for 24 s -> land ->
disarm. Afterwards it renders the flight log with ``companion report`` (pictures, RMSE
table, the log itself copied beside them), prints the RMSE, and ends every process it
started. Exit code 0 only when the whole mission succeeded.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
NS = "quad1"


def _say(msg: str) -> None:
    print(f"demo: {msg}", flush=True)


@contextlib.contextmanager
def managed_process(args: list[str], log: Path, cwd: Path) -> Iterator[subprocess.Popen[bytes]]:
    with log.open("wb") as fh:
        proc = subprocess.Popen(
            args,
            cwd=cwd,
            stdout=fh,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            start_new_session=True,
        )
        try:
            yield proc
        finally:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(10.0)
                except subprocess.TimeoutExpired:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait(5.0)


def wait_until(pred: Callable[[], Any], timeout_s: float, what: str) -> Any:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        v = pred()
        if v:
            return v
        time.sleep(0.2)
    raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def takeoff(session: Any, altitude_m: float, timeout_s: float = 20.0) -> None:
    """``takeoff`` over Zenoh, asked again while a pre-arm check fails for a moment (see
    :func:`companion.io.commands.takeoff_when_ready`)."""
    from companion.io.commands import takeoff_when_ready

    reply = takeoff_when_ready(session, NS, altitude_m, timeout_s)
    if not reply or not reply.get("accepted"):
        raise RuntimeError(f"takeoff was not accepted: {reply}")


def service_config_for_sim(work: Path, controller: str = "paper", path: str = "rates") -> Path:
    """The shipped service config, pointed at ``python -m sim run``'s Zenoh endpoint
    (config/sim/run.toml) with its flight log in ``work/logs``; written to ``work``."""
    text = (ROOT / "config" / "companion.toml").read_text()
    text = text.replace('controller = "paper"', f'controller = "{controller}"')
    text = text.replace('command_path = "rates"', f'command_path = "{path}"')
    text = text.replace('dir = "logs"', f'dir = "{work / "logs"}"')
    text = text.replace("connect = []", 'connect = ["tcp/127.0.0.1:7448"]', 1)
    cfg = work / "companion.toml"
    cfg.write_text(text)
    return cfg


@dataclass
class SimulatedStack:
    """``python -m sim run`` and ``companion run`` started by :func:`simulated_stack`."""

    sim: subprocess.Popen[bytes]
    service: subprocess.Popen[bytes]
    session: Any  # a Zenoh session connected to the service

    def state(self) -> str:
        """The service's state from a status query ("" without a reply); raises when
        either process has exited."""
        from companion.io.commands import get_status

        for proc, name in ((self.sim, "simulator"), (self.service, "service")):
            if proc.poll() is not None:
                raise RuntimeError(f"the {name} exited with code {proc.returncode}")
        st = get_status(self.session, NS, 1.0)
        return str(st.get("state", "")) if st else ""


@contextlib.contextmanager
def simulated_stack(
    work: Path, cfg: Path, say: Callable[[str], None] = lambda _: None
) -> Iterator[SimulatedStack]:
    """Start the simulator and the service on ``cfg`` (logs in ``work``) and a Zenoh
    session to the service; everything ends when the context exits."""
    from companion.io.zenoh_session import open_session, peer_config

    with contextlib.ExitStack() as stack:
        say("starting the simulator (python -m sim run) ...")
        sim = stack.enter_context(
            managed_process([sys.executable, "-m", "sim", "run", "--quiet"], work / "sim.log", ROOT)
        )
        say("starting the service (companion run) ...")
        svc = stack.enter_context(
            managed_process(
                [sys.executable, "-m", "companion", "run", "--config", str(cfg)],
                work / "service.log",
                ROOT,
            )
        )
        session = stack.enter_context(open_session(peer_config(connect=["tcp/127.0.0.1:7447"])))
        yield SimulatedStack(sim, svc, session)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", default="reports/demo", help="report folder")
    ap.add_argument("--controller", default="paper", choices=("paper", "geometric"))
    ap.add_argument("--path", default="rates", choices=("rates", "actuators"))
    ap.add_argument("--speed", type=float, default=1.2, help="figure-eight speed, m/s")
    ap.add_argument("--duration", type=float, default=24.0, help="figure-eight duration, s")
    args = ap.parse_args(argv)

    from companion.io.commands import send_command

    out = Path(args.out).resolve()
    work = Path(tempfile.mkdtemp(prefix="companion-demo-"))
    cfg = service_config_for_sim(work, args.controller, args.path)
    ok = False
    with simulated_stack(work, cfg, _say) as stack:
        session, state = stack.session, stack.state

        def command(line: str) -> None:
            reply = send_command(session, NS, line, 5.0)
            if not reply or not reply.get("accepted"):
                raise RuntimeError(f"command {line!r} was not accepted: {reply}")
            _say(f"{line!r} accepted")

        try:
            wait_until(lambda: state() == "ready", 90.0, "the service to be ready")
            _say("service ready (mocap fresh, PX4 telemetry flowing)")
            takeoff(session, 1.0)
            _say("'takeoff 1.0' accepted")
            wait_until(lambda: state() == "flying", 30.0, "take-off")
            _say("hovering")
            time.sleep(3.0)
            command(f"path name=figure8 speed={args.speed:g} duration={args.duration:g}")
            t_path = time.monotonic()
            wait_until(
                lambda: time.monotonic() - t_path > args.duration + 4.0 and state() == "flying",
                args.duration + 30.0,
                "the figure-eight",
            )
            command("land")
            wait_until(lambda: state() in ("ready", "waiting"), 40.0, "landing and disarm")
            _say("landed and disarmed")
            ok = True
        except (TimeoutError, RuntimeError) as exc:
            _say(f"FAILED: {exc}")
            for name in ("service.log", "sim.log"):
                tail = (work / name).read_text(errors="replace").splitlines()[-15:]
                print(f"--- last lines of {name} ---\n" + "\n".join(tail), file=sys.stderr)
    # every process has ended here (the ExitStack stopped them)
    logs = sorted((work / "logs").glob("*.mcap"))
    if not logs:
        _say("no flight log was written")
        return 1
    out.mkdir(parents=True, exist_ok=True)
    log = out / logs[-1].name
    shutil.copy2(logs[-1], log)
    for name in ("service.log", "sim.log"):
        shutil.copy2(work / name, out / name)
    rep = subprocess.run(
        [sys.executable, "-m", "companion", "report", str(log), "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    print(rep.stderr, file=sys.stderr, end="")
    if rep.returncode != 0:
        _say(f"companion report failed (exit {rep.returncode})")
        return 1
    summary = json.loads(rep.stdout.strip().splitlines()[-1])
    for row in summary.get("results", []):
        _say(
            f"{row.get('scenario', 'flight')}: RMSE {row['rmse_cm']:.2f} cm, "
            f"max {row['max_cm']:.2f} cm "
            f"(3-D position error against the reference, estimate as flown)"
        )
    _say(f"report written to {out}/ (pictures, table.md, flight log)")
    shutil.rmtree(work, ignore_errors=True)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
