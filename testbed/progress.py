"""Progress display for long work (tqdm on stderr); silent with ``--quiet``."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")


def progress(
    items: Iterable[T], *, total: int | None = None, desc: str = "", quiet: bool = False
) -> Iterator[T]:
    """Iterate ``items`` with a progress bar unless ``quiet``."""
    if quiet:
        yield from items
        return
    yield from tqdm(items, total=total, desc=desc, dynamic_ncols=True, leave=False)


def bar(total: int | None, desc: str = "", quiet: bool = False) -> tqdm:
    """A manual progress bar (``.update(n)``, ``.set_postfix(...)``), disabled when ``quiet``."""
    return tqdm(total=total, desc=desc, disable=quiet, dynamic_ncols=True, leave=False)
