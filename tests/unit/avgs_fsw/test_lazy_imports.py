"""`avgs_fsw.app.lazy_imports` names every module the guidance step imports on first use, and no more.

Each case flies a whole paper-lab landing of the guidance step in a fresh interpreter
(`hil.benchmarks.guidance.landing_cycles`: the simulator's world and the step, cycle by
cycle) after importing what `lazy_imports` names for its settings, and counts the scipy modules that the flight then imported on top: none may be new. Where `lazy_imports`
names nothing, the flight must import no scipy at all (a start that prefetched scipy for
nothing costs half a second of CPU beside the simulator's start). The simulator's world
imports none either (its noise table is computed without scipy.special).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from avgs_fsw.app import lazy_imports
from avgs_fsw.params import from_mapping
from hil.sil import guidance_for_mode
from sim_bridge.scenario import load_scenario

_CHILD = r"""
import importlib, json, sys
from avgs_fsw.app import lazy_imports
from avgs_fsw.core.guidance import GuidanceParams
from avgs_fsw.params import from_mapping
from hil.sil import guidance_for_mode
from sim_bridge.scenario import load_scenario
mode, extra = sys.argv[1], json.loads(sys.argv[2])
scenario = load_scenario("paper-lab")
params = from_mapping(GuidanceParams, {**guidance_for_mode(scenario, mode), **extra}, where="guidance")
for name in lazy_imports(params):
    importlib.import_module(name)
before = {m for m in sys.modules if m.startswith("scipy")}
from hil.benchmarks.guidance import landing_cycles
flown, cycles = landing_cycles("paper-lab", 3, mode, tuple(extra.items()))
assert flown == params
after = {m for m in sys.modules if m.startswith("scipy")}
print(json.dumps({"cycles": len(cycles), "prefetched": sorted(before), "new": sorted(after - before)}))
"""


def _fly(mode: str, extra: dict[str, object]) -> dict[str, object]:
    out = subprocess.run([sys.executable, "-c", _CHILD, mode, json.dumps(extra)], capture_output=True,
                         text=True, timeout=120, check=True)
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


@pytest.mark.parametrize(("mode", "extra"), [
    ("guided", {}),
    ("guided-digital", {}),
    ("guided-lab", {}),
    ("guided", {"spot_score": "shadow"}),
])
def test_a_landing_imports_nothing_that_lazy_imports_does_not_name(mode: str, extra: dict[str, object]) -> None:
    flown = _fly(mode, extra)
    assert isinstance(flown["cycles"], int) and flown["cycles"] > 20  # a whole landing was flown
    assert flown["new"] == [], f"{mode} {extra}: imported during the landing: {flown['new']}"


def test_the_default_and_the_paper_digital_rule_prefetch_nothing() -> None:
    from avgs_fsw.core.guidance import GuidanceParams

    scenario = load_scenario("paper-lab")
    for mode in ("guided", "guided-digital"):
        params = from_mapping(GuidanceParams, guidance_for_mode(scenario, mode), where="guidance")
        assert lazy_imports(params) == ()
    lab = from_mapping(GuidanceParams, guidance_for_mode(scenario, "guided-lab"), where="guidance")
    assert lazy_imports(lab) == ("scipy.signal",)
    assert lazy_imports(None) == ("scipy.ndimage", "scipy.signal")  # a server: any settings may come
