"""``extends``: a config file loads another first and is merged over it (companion.config)."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.config import CONFIG_DIR
from companion.section import ConfigError, Section
from companion.service.config import load_service_config

pytestmark = pytest.mark.unit

BASE = """
top = 1
list = [1, 2, 3]
[a]
x = 1.0
y = "base"
[a.deep]
z = true
keep = 5
[[motors]]
n = 1
[[motors]]
n = 2
"""


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_extends_merges_tables_key_by_key_and_replaces_the_rest(tmp_path: Path) -> None:
    base = _write(tmp_path / "base" / "base.toml", BASE)
    top = _write(
        tmp_path / "top.toml",
        'extends = "base/base.toml"\n'  # relative to this file
        'list = [9]\n[a]\ny = "top"\nw = 2\n[a.deep]\nz = false\n[[motors]]\nn = 7\n',
    )
    s = Section.from_file(top)
    assert s.source == f"{top} (extends {base})"
    assert s.integer("top", 0, 9) == 1  # from the base
    assert s.vector("list", 0, 10, "1", 1).tolist() == [9.0]  # arrays are replaced
    a = s.table("a")
    assert (a.number("x", 0, 2, "1"), a.string("y"), a.integer("w", 0, 9)) == (1.0, "top", 2)
    deep = a.table("deep")
    assert deep.boolean("z") is False and deep.integer("keep", 0, 9) == 5
    motors = s.tables("motors")  # an array of tables is replaced whole, too
    assert [m.integer("n", 0, 9) for m in motors] == [7]
    for section in (deep, a, *motors, s):
        section.done()


def test_each_key_names_the_file_it_came_from(tmp_path: Path) -> None:
    base = _write(tmp_path / "base.toml", BASE)
    top = _write(tmp_path / "top.toml", 'extends = "base.toml"\n[a]\nx = 5.0\nxx = 1\n')
    a = Section.from_file(top).table("a")
    with pytest.raises(ConfigError, match=rf"^{top}: a\.x = 5\.0 is out of range"):
        a.number("x", 0.0, 2.0, "1")
    with pytest.raises(ConfigError, match=rf"^{base}: a\.y = 'base' is not allowed"):
        a.string("y", ("other",))
    # a missing key was in neither file: both are named
    with pytest.raises(ConfigError, match=rf"^{top} \(extends {base}\): missing key a\.v"):
        a.number("v", 0.0, 2.0, "1")
    a.number("x", 0.0, 10.0, "1")
    a.string("y")
    a.table("deep")
    with pytest.raises(ConfigError, match=rf"^{top}: unknown key a\.xx \(did you mean a\.x\?\)"):
        a.done()


def test_extends_chains_and_absolute_paths(tmp_path: Path) -> None:
    first = _write(tmp_path / "one.toml", "[t]\na = 1\nb = 1\nc = 1\n")
    _write(tmp_path / "sub" / "two.toml", f'extends = "{first}"\n[t]\nb = 2\nc = 2\n')
    three = _write(tmp_path / "three.toml", 'extends = "sub/two.toml"\n[t]\nc = 3\n')
    s = Section.from_file(three)
    t = s.table("t")
    assert [t.integer(k, 0, 9) for k in "abc"] == [1, 2, 3]
    assert s.source == f"{three} (extends {tmp_path / 'sub' / 'two.toml'} -> {first})"


def test_extends_cycles_and_bad_references_are_refused(tmp_path: Path) -> None:
    _write(tmp_path / "a.toml", 'extends = "b.toml"\n')
    _write(tmp_path / "b.toml", 'extends = "c.toml"\n')
    _write(tmp_path / "c.toml", 'extends = "a.toml"\n')
    with pytest.raises(ConfigError, match=r"c\.toml: extends = 'a\.toml' is a cycle: .*a\.toml"):
        Section.from_file(tmp_path / "a.toml")
    own = _write(tmp_path / "self.toml", 'extends = "self.toml"\n')
    with pytest.raises(ConfigError, match="is a cycle"):
        Section.from_file(own)
    missing = _write(tmp_path / "m.toml", 'extends = "nope.toml"\n')
    with pytest.raises(ConfigError, match=rf"^{missing}: extends = 'nope\.toml': .* not found"):
        Section.from_file(missing)
    number = _write(tmp_path / "n.toml", "extends = 3\n")
    with pytest.raises(ConfigError, match=r"extends = 3 is not a string"):
        Section.from_file(number)


def test_unknown_key_in_the_extending_service_config_is_named_with_that_file(
    tmp_path: Path,
) -> None:
    top = _write(
        tmp_path / "mine.toml",
        f'extends = "{CONFIG_DIR / "companion.toml"}"\n[safety]\nmocap_stale_ms = 150\n',
    )
    with pytest.raises(ConfigError) as exc:
        load_service_config(top)
    assert str(exc.value).startswith(f"{top}: unknown key safety.mocap_stale_ms")
    assert "did you mean safety.mocap_stale_s?" in str(exc.value)
    # a rule between keys names the file of the key it reports
    top.write_text(top.read_text().replace("mocap_stale_ms = 150", "mocap_hold_after_s = 0.1"))
    with pytest.raises(ConfigError, match=rf"^{top}: safety\.mocap_hold_after_s: 0\.1 must be >"):
        load_service_config(top)


def test_the_simulator_service_config_extends_the_shipped_one() -> None:
    sim = load_service_config(CONFIG_DIR / "companion-sim.toml")
    shipped = load_service_config()
    assert sim.zenoh.connect == ("tcp/127.0.0.1:7448",)
    assert sim.mocap.key == "mocap/quad/pose"
    assert sim.zenoh.listen == shipped.zenoh.listen
    assert sim.namespace == shipped.namespace and sim.mocap.frame is shipped.mocap.frame
    assert sim.mavlink == shipped.mavlink and sim.control == shipped.control
    assert repr(sim.safety) == repr(shipped.safety)  # (holds arrays: no ==)
    # the endpoints are the simulator's (config/sim/run.toml)
    run = Section.from_file(CONFIG_DIR / "sim" / "run.toml")
    assert run.table("zenoh").string("listen") in sim.zenoh.connect
    assert run.table("mocap").string("key") == sim.mocap.key
