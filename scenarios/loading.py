"""Loading, checking, overriding and writing scenario files (TOML).

Every failure is a :class:`~scenarios.errors.ScenarioError` whose one-line message names the
file, the dotted key and what was expected.
"""

from __future__ import annotations

import json
import math
import os
import stat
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
# A scenario is a few kilobytes of TOML (the shipped ones are under 8 kB): anything larger
# is refused before it is read (a 2 GB file would take seconds and gigabytes to parse).
MAX_SCENARIO_BYTES = 1 << 20
# The team's thetas (one (n_features, 6**m) float64 matrix per CE-Q agent, 6**m joint
# actions) must fit in memory with room to spare: refused beyond this at load.
THETA_LIMIT_BYTES = 4 << 30
N_ACTIONS = 6  # stay, north, south, east, west, up/down (learner.game.N_ACTIONS)


def shipped_names() -> list[str]:
    """Names of the scenarios that ship with the package, sorted."""
    folder = resources.files(SHIPPED_PACKAGE)
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def resolve_source(name_or_path: str | Path) -> Path:
    """The file for a shipped scenario name or a path; refuses what is neither."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or os.path.lexists(path) or "/" in str(name_or_path):
        _check_file(path)
        return path
    shipped = resources.files(SHIPPED_PACKAGE) / f"{name_or_path}.toml"
    if not shipped.is_file():
        names = ", ".join(shipped_names())
        raise ScenarioError(
            str(name_or_path), "", f"not a file and not a shipped scenario (shipped: {names})"
        )
    return Path(str(shipped))


def _check_file(path: Path) -> None:
    """Refuse what is not a readable regular file of a sane size, saying what it is."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise ScenarioError(str(path), "", "no such scenario file") from None
    except OSError as exc:  # a symlink loop, a path through a file, no permission
        raise ScenarioError(str(path), "", f"cannot be read ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise ScenarioError(str(path), "", "is a folder; expected a scenario file (.toml)")
    if not stat.S_ISREG(st.st_mode):
        raise ScenarioError(
            str(path), "", "not a regular file (a device or a pipe); expected a scenario file"
        )
    if st.st_size > MAX_SCENARIO_BYTES:
        raise ScenarioError(
            str(path),
            "",
            f"{st.st_size} bytes; expected a scenario file of at most {MAX_SCENARIO_BYTES} bytes",
        )


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and fully check a scenario given by shipped name (``lab_2drone``) or by path.

    A file may start from another scenario with ``extends = "NAME_OR_PATH"`` (a shipped name,
    or a path relative to the file): its tables are merged key by key over the base's, arrays
    and values replace the base's. Run folders get the fully resolved scenario.
    """
    path = resolve_source(name_or_path)
    return scenario_from_dict(_read_with_bases(path, ()), str(path))


def _read_toml(path: Path) -> dict[str, Any]:
    _check_file(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(str(path), "", f"not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise ScenarioError(str(path), "", "not a UTF-8 text file") from None
    except OSError as exc:
        raise ScenarioError(str(path), "", f"cannot be read ({exc.strerror})") from None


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
    if isinstance(got, float) and not math.isfinite(got):
        shown = f" (got {got})"  # as TOML writes it: inf, nan
    else:
        shown = "" if isinstance(got, dict) else f" (got {json.dumps(got, default=str)})"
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
    _check_theta_memory(s, source)
    _check_pads(s, source)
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


def theta_bytes(s: Scenario) -> int:
    """Bytes of the whole team's thetas for the scenario's learner.

    Per agent a float64 (n_features, n_columns) matrix, n_features = m x (nx + ny + nz) for FSR
    or m x ``rbf_centres`` for RBF, n_columns = 6**m joint actions (6 for the baseline).
    """
    m, g, lr = len(s.uavs), s.grid, s.learner
    per_uav = lr.rbf_centres if lr.approx == "rbf" else g.nx + g.ny + g.nz
    columns = N_ACTIONS if lr.approx == "baseline" else N_ACTIONS**m
    features = per_uav if lr.approx == "baseline" else m * per_uav
    return m * features * columns * 8


def _check_theta_memory(s: Scenario, source: str) -> None:
    need = theta_bytes(s)
    if need > THETA_LIMIT_BYTES:
        m = len(s.uavs)
        raise ScenarioError(
            source,
            "uavs",
            f"{m} UAVs: the {s.learner.approx} team's thetas ({N_ACTIONS}^{m} = "
            f"{N_ACTIONS**m:,} joint actions) need {_size(need)}; expected at most "
            f"{_size(THETA_LIMIT_BYTES)} (the limit for one machine's memory): fewer UAVs, "
            'a smaller grid, or learner.approx = "baseline"',
        )


def _size(nbytes: float) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if nbytes < 1024 or unit == "PiB":
            return f"{nbytes:.3g} {unit}"
        nbytes /= 1024
    return f"{nbytes:.3g} PiB"


def _check_pads(s: Scenario, source: str) -> None:
    """Two pads closer than two hulls plus the minimum separation would start in a collision."""
    clearance = s.drone.hull_size_m + s.world.min_separation_m
    pads = [(k, u) for k, u in enumerate(s.uavs) if u.pad_m is not None]
    for a, (i, u) in enumerate(pads):
        for j, v in pads[a + 1 :]:
            assert u.pad_m is not None and v.pad_m is not None
            d = math.dist(u.pad_m, v.pad_m)
            if d < clearance:
                raise ScenarioError(
                    source,
                    f"uavs[{j}].pad_m",
                    f"{list(v.pad_m)} is {d:.3f} m from {u.name}'s pad {list(u.pad_m)} "
                    f"(uavs[{i}]); expected pads at least {clearance:.3f} m apart "
                    "(drone.hull_size_m + world.min_separation_m)",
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
