"""Fuzzing the scenario loader (hypothesis, bounded): any bytes, any TOML, any value at any key
give either a scenario or a one-line :class:`scenarios.InputError`, never another exception."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scenarios import InputError, Scenario, load_scenario, scenario_from_dict

# A few seconds per property on a loaded machine.
FUZZ = settings(
    max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None
)
BASE = load_scenario("lab_2drone").model_dump(mode="json", exclude_none=True)

scalars = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
)
values = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


PATHS = _paths(BASE)


def _set(data: Any, path: tuple[Any, ...], value: Any) -> Any:
    import copy

    out = copy.deepcopy(data)
    node = out
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value
    return out


def _loads_or_one_line(fn: Any, *args: Any) -> Scenario | None:
    try:
        return fn(*args)
    except InputError as exc:
        assert "\n" not in str(exc), str(exc)
        assert str(exc).strip()
        return None


@FUZZ
@given(st.sampled_from(PATHS), values)
def test_any_value_at_any_key(path: tuple[Any, ...], value: Any) -> None:
    _loads_or_one_line(scenario_from_dict, _set(BASE, path, value), "fuzz.toml")


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(PATHS), values), min_size=1, max_size=4))
def test_several_values_through_a_toml_file(changes: list[tuple[tuple[Any, ...], Any]]) -> None:
    data: Any = BASE
    for path, value in changes:
        try:
            data = _set(data, path, value)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier change replaced the table this path runs through
    try:
        text = tomli_w.dumps(data)
    except (TypeError, ValueError):
        return  # not representable as TOML (None values): nothing a user could write
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.toml"
        path.write_text(text)
        _loads_or_one_line(load_scenario, path)


@FUZZ
@given(st.binary(max_size=2000))
def test_any_bytes_as_a_scenario_file(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.toml"
        path.write_bytes(data)
        _loads_or_one_line(load_scenario, path)


@FUZZ
@given(st.text(max_size=400))
def test_any_text_after_extends(text: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.toml"
        path.write_text('extends = "lab_2drone"\n' + text, encoding="utf-8")
        _loads_or_one_line(load_scenario, path)
