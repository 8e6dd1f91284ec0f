"""Lockstep landings land where they landed before the lockstep wire was made event-driven and lean.

The touchdown points below were flown at commit eaccb4e (before the state set
went to the flight software only at the cycle boundaries, before the wake
descriptor, the re-sends and the faster steps). Every change since keeps them
bit for bit; a change that moves them must say so here and in
docs/performance.md.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.sil import SilOptions, run_sil

pytestmark = pytest.mark.timeout(300)

FAST = ("surface.spacing_m=0.25",)

#: (mode, seed) -> touchdown (north m, east m) on paper-digital with FAST, flown at eaccb4e.
TOUCHDOWNS = {
    ("guided", 0): (40.79299186419075, -131.04577390205125),
    ("guided", 1): (20.465547133664913, 208.57488888802948),
    ("guided-lab", 2): (8.744746005028036, -87.47773633113655),
    ("guided-digital", 3): (-47.52769152444157, -130.94357356373092),
    ("unguided", 4): (28.427809422973922, -39.74512335620539),
}


@pytest.mark.parametrize(("mode", "seed"), list(TOUCHDOWNS))
def test_the_lockstep_touchdown_is_unchanged(mode: str, seed: int, tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch, avgs_cache_dir: Path) -> None:
    monkeypatch.setenv("AVGS_CACHE_DIR", str(avgs_cache_dir))
    s = run_sil(SilOptions(mode=mode, seed=seed, overrides=FAST, out=tmp_path / "run", gcs_url=None, plots=False,
                           save_scans=False))
    assert s["failure"] is None and s["missed_cycles"] == 0
    td = s["touchdown"]
    assert (td["x_m"], td["y_m"]) == TOUCHDOWNS[(mode, seed)]
