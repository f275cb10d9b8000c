"""Scenario loading: shipped files, round trips, and every kind of bad input."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from scenarios import (
    ScenarioError,
    load_scenario,
    scenario_from_dict,
    shipped_names,
    to_toml,
    with_overrides,
)


def test_shipped_scenarios_load_and_round_trip() -> None:
    assert {"lab_2drone", "paper_sim_3uav"} <= set(shipped_names())
    for name in shipped_names():
        s = load_scenario(name)
        assert s.name == name
        again = scenario_from_dict(tomllib.loads(to_toml(s)))
        assert again == s


def test_lab_and_paper_shapes() -> None:
    lab = load_scenario("lab_2drone")
    assert (lab.grid.nx, lab.grid.ny, lab.grid.nz, len(lab.uavs)) == (7, 7, 4, 2)
    sim = load_scenario("paper_sim_3uav")
    assert (sim.grid.nx, sim.grid.ny, sim.grid.nz, len(sim.uavs)) == (7, 7, 5, 3)


def test_field_cells_orientation() -> None:
    s = load_scenario("lab_2drone")
    base = s.model_dump(mode="json")
    base["field"]["mask"] = ["#......"] + ["......."] * 5 + ["......#"]
    t = scenario_from_dict(base)
    # First row is north (largest y): its first char is (x=0, y=6).
    assert t.field_cells() == ((0, 6), (6, 0))


def _bad(tmp_path: Path, edit) -> str:
    data = load_scenario("lab_2drone").model_dump(mode="json", exclude_none=True)
    edit(data)
    path = tmp_path / "bad.toml"
    import tomli_w

    path.write_text(tomli_w.dumps(data))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert str(path) in msg
    return msg


def test_unknown_key(tmp_path: Path) -> None:
    msg = _bad(tmp_path, lambda d: d["learner"].update(alpah=0.1))
    assert "learner.alpah" in msg and "unknown key" in msg and "alpha" in msg


def test_wrong_type(tmp_path: Path) -> None:
    msg = _bad(tmp_path, lambda d: d["grid"].update(nx="seven"))
    assert "grid.nx" in msg and "integer" in msg


def test_out_of_range(tmp_path: Path) -> None:
    msg = _bad(tmp_path, lambda d: d["learner"].update(alpha=1.5))
    assert "learner.alpha" in msg and "1" in msg


def test_field_cell_outside_grid(tmp_path: Path) -> None:
    msg = _bad(tmp_path, lambda d: d["field"].update(mask=[*d["field"]["mask"][:-1], "........#"]))
    assert "field.mask[6]" in msg and "outside the grid" in msg


def test_field_wrong_rows(tmp_path: Path) -> None:
    msg = _bad(tmp_path, lambda d: d["field"].update(mask=d["field"]["mask"][:-1]))
    assert "field.mask" in msg and "7 rows" in msg


def test_empty_field(tmp_path: Path) -> None:
    msg = _bad(tmp_path, lambda d: d["field"].update(mask=["......."] * 7))
    assert "field.mask" in msg and "empty" in msg


def test_more_uavs_than_cells(tmp_path: Path) -> None:
    def edit(d):
        d["grid"].update(nx=1, ny=1, nz=1)
        d["field"]["mask"] = ["#"]

    msg = _bad(tmp_path, edit)
    assert "uavs" in msg and "at most 1" in msg


def test_bad_field_character(tmp_path: Path) -> None:
    msg = _bad(tmp_path, lambda d: d["field"].update(mask=["..x....", *d["field"]["mask"][1:]]))
    assert "field.mask" in msg and "'x'" in msg


def test_rate_not_dividing_physics(tmp_path: Path) -> None:
    physics = load_scenario("lab_2drone").physics.rate_hz
    rate = next(r for r in range(physics // 3, physics) if physics % r)
    msg = _bad(tmp_path, lambda d: d["mocap"].update(rate_hz=rate))
    assert "mocap.rate_hz" in msg and "does not divide" in msg and str(physics) in msg


def test_duplicate_rank(tmp_path: Path) -> None:
    msg = _bad(tmp_path, lambda d: d["uavs"][1].update(rank=1))
    assert "uavs.rank" in msg


def test_not_toml(tmp_path: Path) -> None:
    path = tmp_path / "x.toml"
    path.write_text("this is = = not toml")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(path)


def test_missing_file_and_unknown_name() -> None:
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario("nowhere/absent.toml")
    with pytest.raises(ScenarioError, match="shipped: .*lab_2drone"):
        load_scenario("not_a_scenario")


def test_overrides_are_rechecked() -> None:
    s = load_scenario("lab_2drone")
    t = with_overrides(s, {"learner.alpha": 0.2, "seed": 11})
    assert t.learner.alpha == 0.2 and t.seed == 11 and s.learner.alpha == 0.1
    with pytest.raises(ScenarioError, match="learner.alpha"):
        with_overrides(s, {"learner.alpha": -1.0})


def test_extends_merges_tables_over_the_base(tmp_path: Path) -> None:
    child = tmp_path / "child.toml"
    child.write_text('name = "child"\nextends = "lab_2drone"\n[mocap]\nloss_rate = 0.2\n')
    s = load_scenario(child)
    base = load_scenario("lab_2drone")
    assert s.name == "child" and s.mocap.loss_rate == 0.2
    # Untouched keys of a merged table and whole untouched sections come from the base.
    assert s.mocap.rate_hz == base.mocap.rate_hz and s.grid == base.grid and s.uavs == base.uavs
    # The resolved text stands alone: no `extends` left in it.
    assert "extends" not in to_toml(s) and scenario_from_dict(tomllib.loads(to_toml(s))) == s


def test_extends_relative_path_and_errors(tmp_path: Path) -> None:
    (tmp_path / "a.toml").write_text('name = "a"\nextends = "b.toml"\n')
    (tmp_path / "b.toml").write_text('name = "b"\nextends = "a.toml"\n')
    with pytest.raises(ScenarioError, match="extends.*cycle"):
        load_scenario(tmp_path / "a.toml")
    (tmp_path / "c.toml").write_text('name = "c"\nextends = "missing_base"\n')
    with pytest.raises(ScenarioError, match=r"c\.toml: extends: .*shipped"):
        load_scenario(tmp_path / "c.toml")
    (tmp_path / "d.toml").write_text('name = "d"\nextends = 3\n')
    with pytest.raises(ScenarioError, match="extends: expected a scenario name"):
        load_scenario(tmp_path / "d.toml")
