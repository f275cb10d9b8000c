"""docs/scenarios.md lists every key of the scenario schema, under its own section."""

from __future__ import annotations

import re
from pathlib import Path

from pydantic import BaseModel

from scenarios.model import Scenario

DOC = Path(__file__).resolve().parents[2] / "docs" / "scenarios.md"


def _schema_keys(model: type[BaseModel], prefix: str = "") -> set[tuple[str, str]]:
    """(section, key) of every leaf key; nested sections as dotted names, the top level as ''."""
    keys: set[tuple[str, str]] = set()
    for name, field in model.model_fields.items():
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            keys |= _schema_keys(ann, f"{prefix}.{name}" if prefix else name)
        elif name == "uavs":
            # A list of tables: its own section, and a row at the top level.
            keys |= {("uavs", k) for k in field.annotation.__args__[0].model_fields}  # type: ignore[union-attr]
            keys.add((prefix, name))
        else:
            keys.add((prefix, name))
    return keys


def _documented() -> set[tuple[str, str]]:
    section = ""
    found: set[tuple[str, str]] = set()
    for line in DOC.read_text(encoding="utf-8").splitlines():
        head = re.match(r"^### `\[\[?([\w.]+)\]\]?`", line)
        if head:
            section = head.group(1)
        elif line.startswith("### Top level"):
            section = ""
        row = re.match(r"^\| `(\w+)` \|", line)
        if row:
            found.add((section, row.group(1)))
    return found


def test_every_scenario_key_is_documented_in_its_section() -> None:
    missing = _schema_keys(Scenario) - _documented()
    assert not missing, f"docs/scenarios.md lacks {sorted(missing)}"


def test_the_doc_lists_no_key_the_schema_does_not_have() -> None:
    extra = _documented() - _schema_keys(Scenario)
    assert not extra, f"docs/scenarios.md lists keys the schema lacks: {sorted(extra)}"
