"""Loading, checking, overriding and writing scenario files (TOML).

Every failure is a :class:`~scenarios.errors.ScenarioError` whose one-line message names the
file, the dotted key and what was expected.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import tomli_w
from pydantic import ValidationError

from scenarios.errors import ScenarioError
from scenarios.model import Scenario

SHIPPED_PACKAGE = "scenarios.shipped"


def shipped_names() -> list[str]:
    """Names of the scenarios that ship with the package, sorted."""
    folder = resources.files(SHIPPED_PACKAGE)
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def resolve_source(name_or_path: str | Path) -> Path:
    """The file for a shipped scenario name or a path; refuses what is neither."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists() or "/" in str(name_or_path):
        if not path.is_file():
            raise ScenarioError(str(path), "", "no such scenario file")
        return path
    shipped = resources.files(SHIPPED_PACKAGE) / f"{name_or_path}.toml"
    if not shipped.is_file():
        names = ", ".join(shipped_names())
        raise ScenarioError(
            str(name_or_path), "", f"not a file and not a shipped scenario (shipped: {names})"
        )
    return Path(str(shipped))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and fully check a scenario given by shipped name (``lab_2drone``) or by path.

    A file may start from another scenario with ``extends = "NAME_OR_PATH"`` (a shipped name,
    or a path relative to the file): its tables are merged key by key over the base's, arrays
    and values replace the base's. Run folders get the fully resolved scenario.
    """
    path = resolve_source(name_or_path)
    return scenario_from_dict(_read_with_bases(path, ()), str(path))


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(str(path), "", f"not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise ScenarioError(str(path), "", "not a UTF-8 text file") from None


def _read_with_bases(path: Path, seen: tuple[Path, ...]) -> dict[str, Any]:
    data = _read_toml(path)
    base_ref = data.pop("extends", None)
    if base_ref is None:
        return data
    if not isinstance(base_ref, str):
        raise ScenarioError(str(path), "extends", "expected a scenario name or path (a string)")
    relative = path.parent / base_ref
    try:
        base_path = resolve_source(relative if relative.is_file() else base_ref)
    except ScenarioError as exc:
        raise ScenarioError(str(path), "extends", exc.expected) from None
    if base_path.resolve() in seen or base_path.resolve() == path.resolve():
        raise ScenarioError(str(path), "extends", f"{base_ref!r} extends itself (a cycle)")
    base = _read_with_bases(base_path, (*seen, path.resolve()))
    return _merged(base, data)


def _merged(base: dict[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merged(out[key], value)
        else:
            out[key] = value
    return out


def scenario_from_dict(data: Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate a parsed scenario mapping; ``source`` names it in error messages."""
    try:
        # Through JSON so that strict mode accepts TOML arrays for tuples but refuses
        # strings where numbers are expected.
        scenario = Scenario.model_validate_json(json.dumps(data, default=str))
    except ValidationError as exc:
        raise _first_error(exc, source) from None
    check_consistency(scenario, source)
    return scenario


def _first_error(exc: ValidationError, source: str) -> ScenarioError:
    errors = exc.errors()
    err = errors[0]
    key = _dotted(err["loc"])
    more = f" (and {len(errors) - 1} more problems)" if len(errors) > 1 else ""
    if err["type"] == "extra_forbidden":
        parent = key.rsplit(".", 1)[0] if "." in key else ""
        allowed = _allowed_keys(parent)
        return ScenarioError(source, key, f"unknown key; expected one of: {allowed}{more}")
    if err["type"] == "missing":
        return ScenarioError(source, key, f"required key is missing{more}")
    msg = str(err["msg"]).removeprefix("Value error, ")
    got = err.get("input")
    shown = "" if isinstance(got, dict) else f" (got {json.dumps(got)})"
    return ScenarioError(source, key, f"{msg}{shown}{more}")


def _dotted(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _allowed_keys(parent: str) -> str:
    model: Any = Scenario
    for part in parent.replace("]", "").replace("[", ".").split("."):
        if not part or part.isdigit():
            continue
        field = model.model_fields.get(part)
        if field is None:
            return "?"
        ann = field.annotation
        args = getattr(ann, "__args__", ())
        model = next((a for a in (ann, *args) if hasattr(a, "model_fields")), None)
        if model is None:
            return "?"
    return ", ".join(model.model_fields)


def check_consistency(s: Scenario, source: str) -> None:
    """Checks that span sections: field against grid, UAVs, rates against the physics rate."""
    g = s.grid
    mask = s.field.mask
    if len(mask) != g.ny:
        raise ScenarioError(
            source, "field.mask", f"expected {g.ny} rows (grid.ny), got {len(mask)}"
        )
    for r, row in enumerate(mask):
        if len(row) != g.nx:
            raise ScenarioError(
                source,
                f"field.mask[{r}]",
                f"expected {g.nx} characters (grid.nx), got {len(row)}: a field cell outside the grid",
            )
    if not s.field_cells():
        raise ScenarioError(source, "field.mask", "the field is empty; expected at least one '#'")
    names = [u.name for u in s.uavs]
    for i, n in enumerate(names):
        if names.index(n) != i:
            raise ScenarioError(source, f"uavs[{i}].name", f"duplicate UAV name {n!r}")
    ranks = sorted(u.rank for u in s.uavs)
    if ranks != list(range(1, len(ranks) + 1)):
        raise ScenarioError(
            source, "uavs.rank", f"expected ranks 1..{len(ranks)} each once, got {ranks}"
        )
    cells = g.nx * g.ny * g.nz
    if len(s.uavs) > cells:
        raise ScenarioError(
            source,
            "uavs",
            f"{len(s.uavs)} UAVs do not fit in {cells} cells; expected at most {cells}",
        )
    physics = s.physics.rate_hz
    for key, rate in (
        ("firmware.rate_hz", s.firmware.rate_hz),
        ("link.command_hz", s.link.command_hz),
        ("controller.rate_hz", s.controller.rate_hz),
        ("mocap.rate_hz", s.mocap.rate_hz),
        ("recording.ground_truth_hz", s.recording.ground_truth_hz),
    ):
        if rate > physics:
            raise ScenarioError(
                source, key, f"{rate} Hz is above the physics rate {physics} Hz (physics.rate_hz)"
            )
        if physics % rate:
            divisors = [d for d in range(1, physics + 1) if physics % d == 0 and d >= physics // 20]
            raise ScenarioError(
                source,
                key,
                f"{rate} Hz does not divide the physics rate {physics} Hz; expected one of {divisors}",
            )


def to_toml(s: Scenario) -> str:
    """The fully resolved scenario as TOML text; loading it gives back an equal scenario."""
    return tomli_w.dumps(s.model_dump(mode="json", exclude_none=True))


def with_overrides(
    s: Scenario, overrides: Mapping[str, Any], source: str = "<overrides>"
) -> Scenario:
    """A copy of ``s`` with dotted keys replaced (``{"learner.alpha": 0.2}``), fully re-checked."""
    data = s.model_dump(mode="json", exclude_none=True)
    for dotted, value in overrides.items():
        node: Any = data
        parts = dotted.split(".")
        for part in parts[:-1]:
            if not isinstance(node, dict) or part not in node:
                node = node.setdefault(part, {}) if isinstance(node, dict) else None
            else:
                node = node[part]
            if node is None:
                raise ScenarioError(source, dotted, "no such section")
        node[parts[-1]] = value
    return scenario_from_dict(data, source)
