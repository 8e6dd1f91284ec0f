"""`avgs` imports only the command it runs: its help lists every command without importing any of them.

Each case runs `avgs` in a fresh interpreter and reads which modules it
imported: `avgs --help` none of the command modules and nothing heavy;
a command its own module only, and none of the libraries the other commands
need (SciPy, Matplotlib, SQLite, tqdm, Dask, the campaign harness). The
table the listing is drawn from must name every module of `hil.commands`
with the help line that module registers.
"""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import hil.commands
from hil.cli import COMMANDS, build_parser, command_of

pytestmark = pytest.mark.timeout(120)

#: What only the commands that draw, store or fan out landings need.
OTHERS = ("matplotlib", "sqlite3", "_sqlite3", "tqdm", "dask", "hil.campaign", "hil.campaign_db", "hil.plots",
          "hil.report", "hil.bench")
#: What no listing of options needs.
HEAVY = (*OTHERS, "scipy", "numpy", "cv2", "zenoh", "pymavlink")

_PROBE = """
import json, sys
from hil.cli import main
try:
    rc = main(sys.argv[1:])
except SystemExit as exc:
    rc = exc.code
mods = sorted(m for m in sys.modules)
print(json.dumps({"rc": rc, "modules": mods}), file=sys.__stderr__)
"""


def _imports(argv: list[str], cwd: Path) -> tuple[object, set[str], str]:
    """Exit status, modules imported and stdout of `avgs ARGV` in a new interpreter."""
    done = subprocess.run([sys.executable, "-c", _PROBE, *argv], cwd=cwd, capture_output=True, text=True,
                          timeout=60, stdin=subprocess.DEVNULL)
    last = done.stderr.strip().splitlines()[-1]
    probe = json.loads(last)
    return probe["rc"], set(probe["modules"]), done.stdout


def _among(modules: set[str], names: tuple[str, ...]) -> list[str]:
    return sorted(m for m in modules if any(m == h or m.startswith(h + ".") for h in names))


def _command_modules(modules: set[str]) -> list[str]:
    return sorted(m for m in modules if m.startswith("hil.commands.") and m != "hil.commands.checks")


def test_the_table_names_every_command_module_with_the_help_it_registers() -> None:
    found = {}
    for mod in pkgutil.iter_modules(hil.commands.__path__):
        module = importlib.import_module(f"hil.commands.{mod.name}")
        if getattr(module, "register", None) is None:
            continue
        parser = argparse.ArgumentParser()
        sub = parser.add_subparsers(dest="command")
        module.register(sub)
        for action in sub._choices_actions:
            found[action.dest] = (module.__name__, action.help)
    assert found == {name: (c.module, c.help) for name, c in COMMANDS.items()}


def test_avgs_help_lists_every_command_and_imports_none(tmp_path: Path) -> None:
    rc, modules, out = _imports(["--help"], tmp_path)
    assert rc == 0
    for name, cmd in COMMANDS.items():
        assert name in out and cmd.help.split()[0] in out
    assert _command_modules(modules) == []
    assert _among(modules, HEAVY) == [] and "sim_bridge" not in modules


@pytest.mark.parametrize("argv", [["fsw", "--help"], ["sim", "--help"], ["keygen", "KEY"],
                                  ["fsw", "--mavlink", "garbage://x", "--camera", "zenoh"]],
                         ids=lambda a: " ".join(a))
def test_a_command_imports_its_own_module_and_nothing_the_others_need(argv: list[str], tmp_path: Path) -> None:
    rc, modules, _ = _imports(argv, tmp_path)
    assert rc in (0, 2)
    assert _command_modules(modules) == [COMMANDS[argv[0]].module]
    assert _among(modules, OTHERS) == []
    if argv[0] != "sim":
        assert "sim_bridge" not in modules  # the flight software's side never loads the simulator
    if argv[0] == "keygen" or argv[0] == "fsw" and argv[1] == "--help":
        assert _among(modules, HEAVY) == [] and "avgs_fsw.app" not in modules


def test_the_command_is_the_first_word_that_is_no_option() -> None:
    assert command_of(["-v", "fsw", "--mavlink", "x"]) == "fsw"
    assert command_of(["-vv", "--verbose", "sim"]) == "sim"
    assert command_of(["--", "sil"]) == "sil"
    assert command_of(["-h"]) is None and command_of([]) is None
    assert command_of(["nope", "fsw"]) == "nope"  # not a command: argparse refuses it


def test_the_parser_registers_the_command_run_and_lists_the_others() -> None:
    parser = build_parser("keygen")
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert sorted(sub.choices) == sorted(COMMANDS)
    keygen = sub.choices["keygen"]
    assert any(a.dest == "file" for a in keygen._actions)
    assert not any(a.dest == "mavlink" for a in sub.choices["fsw"]._actions)  # listed only


def test_reading_a_scenario_imports_neither_opencv_nor_the_renderer(tmp_path: Path) -> None:
    # `avgs sil` reads and checks the scenario (and refuses a bad override) before it starts anything:
    # that needs the parameters, not the camera's renderer, the surface builders or OpenCV
    rc, modules, _ = _imports(["sil", "--scenario", "paper-digital", "--set", "camera.no_such_key=1"], tmp_path)
    assert rc == 2
    assert "sim_bridge.scenario" in modules and "sim_bridge.camera.params" in modules
    assert _among(modules, ("cv2", "sim_bridge.camera.render", "scipy", "matplotlib")) == []


_ENTRY = r"""
import atexit, sys, threading, time
import hil.cli

mode = sys.argv[1]
atexit.register(lambda: print("exit handler ran", file=sys.stderr, flush=True))
if mode == "thread":  # a thread Python waits for: the exit must be the normal one, after it
    def late() -> None:
        time.sleep(0.2)
        print("thread finished", flush=True)
    threading.Thread(target=late).start()
sys.argv = ["avgs", *sys.argv[2:]]
hil.cli.entry()
"""


@pytest.mark.parametrize("mode", ["plain", "thread"])
def test_the_program_exits_with_its_status_its_whole_output_and_its_exit_handlers(mode: str, tmp_path: Path) -> None:
    # `avgs drivers` returns 0 after printing the whole listing; `sil --seed -1` returns 2 with one line
    done = subprocess.run([sys.executable, "-c", _ENTRY, mode, "drivers"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0
    assert "zenoh: Scans over Zenoh" in done.stdout  # the whole listing, to its last line, through the pipe
    assert done.stdout.replace("thread finished\n", "").rstrip().endswith("runs the driver contract")
    assert "exit handler ran" in done.stderr
    assert ("thread finished" in done.stdout) == (mode == "thread")
    bad = subprocess.run([sys.executable, "-c", _ENTRY, mode, "sil", "--seed", "-1"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "avgs sil: error: --seed -1" in bad.stderr
    assert "exit handler ran" in bad.stderr
    assert ("thread finished" in bad.stdout) == (mode == "thread")
