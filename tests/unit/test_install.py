"""The onboard install's rules where no network is needed (issue 23; the install itself:
tests/integration/test_onboard_install.py):

* a command whose extra is missing names the extra and the install command and exits 78,
  through the real guard (:func:`companion.cli.common.require_extra`) and ``main`` (and
  ``python -m sim run``'s);
* the guard's module lists (:data:`EXTRA_MODULES`) are what ``pyproject.toml``'s extras
  install, none of it onboard;
* ``companion`` imports none of the extras' libraries until a command of an extra runs;
* a copy of the repository's ``config/`` folder (an onboard install's ``/etc/companion``)
  reads its own vehicle files.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tomllib
from importlib.metadata import packages_distributions, requires
from pathlib import Path

import pytest

from companion.cli import EXIT_CONFIG, main
from companion.cli.common import EXTRA_MODULES, MissingExtra, require_extra
from companion.service.config import load_service_config

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def _name(requirement: str) -> str:
    """The normalised distribution name of a requirement string (PEP 503)."""
    return re.sub(r"[-_.]+", "-", re.split(r"[<>=!~\[; ]", requirement, maxsplit=1)[0]).lower()


def _extra_names(extra: str) -> set[str]:
    """Every distribution extra ``extra`` installs, through ``companion[...]`` in it, and
    what an extra of a requirement adds (``dask[distributed]``: ``distributed``)."""
    out: set[str] = set()
    for req in PYPROJECT["project"]["optional-dependencies"][extra]:
        extras = re.search(r"\[([\w,]+)\]", req)
        wanted = extras.group(1).split(",") if extras else []
        if _name(req) == "companion":
            for e in wanted:
                out |= _extra_names(e)
            continue
        out.add(_name(req))
        for sub in requires(_name(req)) or []:
            if any(re.search(rf"extra == ['\"]{e}['\"]", sub) for e in wanted):
                out.add(_name(sub))
    return out


def test_the_guard_names_the_missing_module_the_extra_and_the_install_command() -> None:
    with pytest.raises(MissingExtra) as caught:
        require_extra("report", "ground", modules=("json", "no_such_module_of_ground"))
    text = str(caught.value)
    assert text.startswith("companion report needs the [ground] extra"), text
    assert "no module no_such_module_of_ground" in text and "json" not in text, text
    assert text.endswith("pip install 'companion[ground]'"), text
    require_extra("report", "ground", modules=("json",))  # all there: nothing raised


@pytest.mark.parametrize(
    ("argv", "module", "extra"),
    [
        (["report", "flight.mcap"], "matplotlib", "ground"),
        (["foxglove", "--duration", "0.1"], "foxglove", "ground"),
        (["tune", "--vehicle", "x500", "--budget", "3"], "jsbsim", "sim,bench"),
        (["tune", "--vehicle", "x500"], "cma", "sim,bench"),
    ],
)
def test_a_command_without_its_extra_exits_78_with_the_install_hint(
    argv: list[str],
    module: str,
    extra: str,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``sys.modules[name] = None`` is Python's own "not importable" (``import`` raises
    ImportError, ``importlib.util.find_spec`` answers None): the module is missing for the
    guard as in an onboard install."""
    monkeypatch.setitem(sys.modules, module, None)
    assert main(argv) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert f"needs the [{extra}] extra" in err and f"no module {module}" in err, err
    assert f"pip install 'companion[{extra}]'" in err, err


def test_the_simulator_without_its_extra_exits_78_with_the_install_hint(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from sim.__main__ import main as sim_main

    monkeypatch.setitem(sys.modules, "jsbsim", None)
    assert sim_main(["run"]) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert err.startswith("python -m sim run needs the [sim] extra"), err
    assert "pip install 'companion[sim]'" in err, err


@pytest.mark.parametrize("extra", sorted(EXTRA_MODULES))
def test_the_guard_s_modules_are_what_the_extra_installs(extra: str) -> None:
    onboard = {_name(r) for r in PYPROJECT["project"]["dependencies"]}
    provides = packages_distributions()
    for module in EXTRA_MODULES[extra]:
        dists = {_name(d) for d in provides.get(module, [])}
        assert dists & _extra_names(extra), (module, dists, extra)
        assert not dists & onboard, f"{module} is onboard, not of [{extra}]"


#: companion's modules of the ground station: imported only by a command after its guard
GROUND_MODULES = ("companion.foxglove_live",)

_PROBE = """
import importlib, importlib.abc, pkgutil, sys
BLOCKED = set(sys.argv[1].split(","))
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is not onboard")
        return None
sys.meta_path.insert(0, Block())
import companion
from companion.cli import build_parser
build_parser()
skip = set(sys.argv[2].split(","))
for m in pkgutil.walk_packages(companion.__path__, "companion."):
    if m.name not in skip and not m.name.endswith(".__main__"):
        importlib.import_module(m.name)
print("ok")
"""


def test_no_companion_module_imports_an_extra_s_library() -> None:
    """Every module of ``companion`` (the ground station's aside) imports, and the CLI's
    parser builds, with the extras' libraries unimportable."""
    blocked = {m for mods in EXTRA_MODULES.values() for m in mods} | {"dask", "psutil"}
    done = subprocess.run(
        [sys.executable, "-c", _PROBE, ",".join(sorted(blocked)), ",".join(GROUND_MODULES)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-3000:]


def test_a_copied_config_folder_reads_its_own_vehicle_files(tmp_path: Path) -> None:
    """A wheel has no ``config/`` beside the package: a copy of the folder (``install -D``
    to /etc/companion) finds ``[vehicle] model = "quadro_xl"`` in its own ``vehicles/``."""
    etc = tmp_path / "etc"
    shutil.copytree(ROOT / "config", etc)
    vehicle = etc / "vehicles" / "quadro_xl.toml"
    text = vehicle.read_text()
    mass = re.search(r"^mass_kg = ([\d.]+)", text, re.M)
    assert mass is not None
    vehicle.write_text(text.replace(mass.group(0), "mass_kg = 2.345"))
    assert load_service_config(etc / "companion.toml").vehicle.mass_kg == 2.345
    shipped = load_service_config(ROOT / "config" / "companion.toml")
    assert shipped.vehicle.mass_kg == float(mass.group(1))
