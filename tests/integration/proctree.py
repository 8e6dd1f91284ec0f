"""The processes a test started: children of a pid, and which of them still live (read from /proc)."""

from __future__ import annotations

from pathlib import Path


def _stat(pid: str) -> list[str] | None:
    try:
        return (Path("/proc") / pid / "stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def children(pid: int, *, live_only: bool = False) -> set[int]:
    """The children of `pid` (with `live_only`, not the zombies among them)."""
    out = set()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        fields = _stat(d.name)
        if fields is not None and int(fields[1]) == pid and not (live_only and fields[0] == "Z"):
            out.add(int(d.name))
    return out


def alive(pids: set[int]) -> set[int]:
    """Those of `pids` that still run (not gone, not zombies)."""
    return {p for p in pids if (fields := _stat(str(p))) is not None and fields[0] != "Z"}
