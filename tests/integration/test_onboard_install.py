"""The onboard install (issue 23): ``pip install companion`` is what the vehicle runs and
nothing else, it installs from binary wheels on the ARM boards labs fly (Raspberry Pi 5,
Jetson Orin: aarch64) as on x86_64, and it flies.

* Every onboard dependency (``[project] dependencies`` of ``pyproject.toml``, and what they
  pull in) resolves to a binary wheel for manylinux aarch64 and x86_64 on CPython 3.11 and
  3.12. ``pip install --dry-run --report`` resolves against the registry as ``pip download
  --only-binary=:all:`` does, reading each wheel's metadata (PEP 658) instead of downloading
  it; the report names the wheel file chosen for each package.
* The project's wheel, installed into a fresh venv with its dependencies and no extra: the
  simulator's, the ground station's and the benchmarks' libraries are not there, a ground
  command says which extra to install and exits 78, and the simulator's mission (take-off,
  a figure-eight, land) is flown by that install's ``companion run`` against ``python -m sim
  run`` of this venv (which has ``[sim]``), through :class:`sim.harness.FlightStack`.

Both need the package registry (the first to resolve, the second to install numpy, scipy,
... from pip's cache or the registry): an unreachable registry fails them, saying so.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest

from sim.harness import PY, ROOT, FlightStack, fly_up, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

#: the onboard computers' CPUs and the CPythons they run
ARCHES = ("aarch64", "x86_64")
PYTHONS = ("3.11", "3.12")
#: the newest glibc a wheel may need: 2.31 (Ubuntu 20.04: Jetson Orin on JetPack 5; JetPack 6
#: has 2.35, Raspberry Pi OS bookworm 2.36). manylinux2014 is manylinux_2_17; pip takes a
#: wheel for any of the tags listed, so each manylinux_2_x up to the newest is named
GLIBC_MINORS = range(17, 32)
#: what the onboard install must not have: the [sim], [ground], [bench] and [mocap] extras'
#: libraries and the test tools (import names)
NOT_ONBOARD = (
    "jsbsim", "pymavlink", "tomli_w", "rosbags", "matplotlib", "foxglove", "cma", "dask",
    "distributed", "psutil", "motioncapture", "pytest",
)  # fmt: skip
#: pip's words when it cannot reach the registry
_OFFLINE = re.compile(
    r"NewConnectionError|Network is unreachable|Temporary failure in name resolution|"
    r"Name or service not known|ProxyError|ConnectTimeout|ReadTimeout|Max retries exceeded"
)


def onboard_requirements() -> list[str]:
    """``[project] dependencies`` of ``pyproject.toml``: what ``pip install companion`` takes."""
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    assert deps and all(isinstance(d, str) for d in deps)
    return list(deps)


def platform_tags(arch: str) -> list[str]:
    return [f"manylinux2014_{arch}", *(f"manylinux_2_{m}_{arch}" for m in GLIBC_MINORS)]


def _pip_failed(what: str, done: subprocess.CompletedProcess[str]) -> str:
    out = done.stdout + done.stderr
    if _OFFLINE.search(out):
        return (
            f"{what}: the package registry is unreachable (this test needs it, as CI has "
            f"it):\n{out[-3000:]}"
        )
    return f"{what} failed (exit {done.returncode}):\n{out[-3000:]}"


@pytest.mark.timeout(240)
@pytest.mark.parametrize("python", PYTHONS)
@pytest.mark.parametrize("arch", ARCHES)
def test_every_onboard_dependency_has_a_manylinux_wheel(
    arch: str, python: str, tmp_path: Path
) -> None:
    reqs = onboard_requirements()
    report = tmp_path / "report.json"
    cmd = [PY, "-m", "pip", "install", "--dry-run", "--ignore-installed", "--quiet"]
    cmd += ["--report", str(report), "--only-binary=:all:", "--retries", "2", "--timeout", "20"]
    cmd += ["--implementation", "cp", "--python-version", python]
    cmd += [a for tag in platform_tags(arch) for a in ("--platform", tag)]
    done = subprocess.run([*cmd, *reqs], capture_output=True, text=True, timeout=200)
    assert done.returncode == 0, _pip_failed(f"resolving {reqs} for cp{python} {arch}", done)
    chosen = {
        item["metadata"]["name"].lower(): item["download_info"]["url"].rsplit("/", 1)[1]
        for item in json.loads(report.read_text())["install"]
    }
    top = {re.split(r"[<>=!~\[; ]", r, maxsplit=1)[0].lower() for r in reqs}
    assert top <= set(chosen), (top - set(chosen), chosen)
    for name, wheel in chosen.items():
        assert wheel.endswith(".whl"), (name, wheel)  # a binary wheel, never an sdist
        # name-version-[build-]python-abi-platform.whl; each part may be a dotted tag set
        py, _abi, plat = wheel[: -len(".whl")].split("-")[-3:]
        assert plat == "any" or arch in plat, (name, wheel)
        assert py.startswith(("cp3", "py3")), (name, wheel)


# --- the wheel in a fresh venv ------------------------------------------------------------------

#: what the wheel is built from (pyproject's packages, readme and licence)
SOURCES = ("pyproject.toml", "README.md", "LICENSE", "companion", "sim", "benchmarks")


def _copy_sources(dest: Path) -> None:
    """The files the wheel is built from, copied (a build in the worktree leaves ``build/``
    behind, whose stale modules a later wheel would carry)."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "results")
    for name in SOURCES:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=ignore)
        else:
            shutil.copy2(src, dest / name)


def _run(cmd: list[str], cwd: Path, timeout_s: float = 180.0) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout_s, env=env)


@pytest.fixture(scope="module")
def onboard_venv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A fresh venv with the project's wheel and only its onboard dependencies: its
    ``bin/`` folder. The venv has no pip of its own: this venv's pip installs into it
    (``pip --python``), from pip's cache where it can."""
    work = tmp_path_factory.mktemp("onboard")
    src, dist, venv = work / "src", work / "dist", work / "venv"
    src.mkdir()
    _copy_sources(src)
    t0 = time.monotonic()
    built = _run(
        [PY, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(dist), str(src)], work
    )
    assert built.returncode == 0, _pip_failed("building the wheel", built)
    (wheel,) = dist.glob("companion-*.whl")
    made = _run([PY, "-m", "venv", "--without-pip", str(venv)], work)
    assert made.returncode == 0, made.stderr
    python = venv / "bin" / "python"
    inst = _run([PY, "-m", "pip", "--python", str(python), "install", "--quiet", str(wheel)], work)
    assert inst.returncode == 0, _pip_failed(f"installing {wheel.name}", inst)
    took = time.monotonic() - t0
    print(f"onboard venv: {wheel.name} built and installed in {took:.0f} s")
    yield venv / "bin"
    shutil.rmtree(work, ignore_errors=True)  # ~300 MB: pytest keeps its last three runs


def test_the_onboard_install_has_none_of_the_extras(onboard_venv: Path) -> None:
    probe = (
        "import importlib.util as u, json, companion\n"
        f"print(json.dumps({{'file': companion.__file__, 'present': [m for m in {NOT_ONBOARD!r}"
        " if u.find_spec(m) is not None]}))"
    )
    done = _run([str(onboard_venv / "python"), "-c", probe], onboard_venv)
    assert done.returncode == 0, done.stderr
    found = json.loads(done.stdout)
    assert found["present"] == [], f"not onboard, yet installed: {found['present']}"
    # the installed package, not the repository's sources
    assert Path(found["file"]).is_relative_to(onboard_venv.parent), found["file"]


@pytest.mark.parametrize(
    ("argv", "extra"),
    [
        (["companion", "report", "flight.mcap"], "ground"),
        (["companion", "foxglove", "--duration", "1"], "ground"),
        (["companion", "tune", "--vehicle", "x500", "--budget", "3"], "sim,bench"),
        (["python", "-m", "sim", "run"], "sim"),
    ],
)
def test_a_command_of_an_extra_says_which_and_exits_78(
    onboard_venv: Path, argv: list[str], extra: str
) -> None:
    """The commands of the extras in the onboard venv (its ``bin/``): the install hint."""
    done = _run([str(onboard_venv / argv[0]), *argv[1:]], onboard_venv.parent, 60.0)
    assert done.returncode == 78, (done.returncode, done.stdout, done.stderr)
    assert f"pip install 'companion[{extra}]'" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr, done.stderr


def test_the_onboard_install_flies_the_simulator_s_mission(
    onboard_venv: Path, tmp_path: Path
) -> None:
    """``python -m sim run`` of this venv, ``companion run`` of the onboard venv: take-off,
    a figure-eight, land, and the flight log written."""
    stack = FlightStack(tmp_path)
    try:
        f = stack.make(companion=[str(onboard_venv / "companion")])
        fly_up(f)
        c = f.client
        r = c.cmd("path name=figure8 speed=1.0 duration=6")
        assert r["accepted"], r
        kind = lambda: (c.last() or {}).get("task", {}).get("kind")  # noqa: E731
        assert wait_for(lambda: kind() == "path", 15.0), f.log_tail()
        assert wait_for(lambda: kind() == "hover", 15.0), f.log_tail()
        r = c.cmd("land")
        assert r["accepted"], r
        assert c.wait_state(("waiting", "ready"), 25.0) in ("waiting", "ready"), f.log_tail()
        texts = " | ".join(f.events())
        assert "landing -> touchdown: touchdown" in texts, texts
    finally:
        stack.close()
    assert list((tmp_path / "logs").glob("*.mcap")), "the onboard service wrote no flight log"
    assert f.svc.args[0] == str(onboard_venv / "companion")  # the onboard venv's service
