"""Checks the commands make of their output paths before doing any work: a bad path is one line at once."""

from __future__ import annotations

from pathlib import Path

from hil.errors import UsageError


def _blocking_ancestor(path: Path) -> Path | None:
    """The nearest existing ancestor of `path` that is not a directory (it cannot hold `path`), if any."""
    for parent in path.parents:
        if parent.exists():
            return None if parent.is_dir() else parent
    return None


def output_file(option: str, path: Path | None) -> None:
    """UsageError naming `option` unless a file can be written at `path` (its directory created if needed)."""
    if path is None:
        return
    if path.is_dir():
        raise UsageError(f"{option} {path}: is a directory")
    blocked = _blocking_ancestor(path)
    if blocked is not None:
        raise UsageError(f"{option} {path}: {blocked} is not a directory")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot write there: {exc.strerror or exc}") from None


def output_dir(option: str, path: Path | None) -> None:
    """UsageError naming `option` unless `path` is, or can be made, a directory."""
    if path is None:
        return
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option} {path}: exists and is not a directory")
    blocked = _blocking_ancestor(path)
    if blocked is not None:
        raise UsageError(f"{option} {path}: {blocked} is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot create the directory: {exc.strerror or exc}") from None
