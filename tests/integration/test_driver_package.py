"""A third-party camera-driver package, outside the repository, installed from a wheel into a venv of its own.

The package (`acme-avgs-camera`, written here into a temporary directory)
registers three drivers in `avgs.camera_drivers` and a contract rig in
`avgs.camera_driver_rigs`: `acmecam`, a synthetic device (a linear scene,
so its subframe means are known); `acmebroken`, whose description is
inconsistent; `acmenoscan`, which lacks scan(). It is built into a wheel
through its own PEP 517 backend and installed with pip into a new venv that
sees avgs and its dependencies but not this checkout's tests; everything
then runs from a directory outside the checkout: the contract by `avgs
drivers --check` and by pytest through the installed plugin, a landing by
`avgs sil --camera acmecam`, and the refusals of the broken drivers at start.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import textwrap
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]

DRIVER_MODULE = '''
"""ACME's camera for avgs: a synthetic device whose scene is a linear ramp (a test pattern generator)."""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import numpy as np

from avgs_fsw.camera.contract import ContractRig
from avgs_fsw.camera.driver import CameraError, CameraInfo, SampleType, clip_request
from avgs_fsw.core.scan import Scan, ScanRequest
from avgs_fsw.params import param


@dataclass(frozen=True, slots=True)
class AcmeOptions:
    """Options of the ACME camera."""

    tfv_deg: float = param(60.0, unit="deg", min=1.0, max=170.0, doc="total field of view, full angle")
    sample_type: str = param("f32", choices=("u16", "f32"), doc="sample type of the scans")


def scene(u, v, t):
    """The ramp the device sees, 0..1 of full scale, at tangent-plane points (u, v)."""
    return np.clip(0.5 + 0.3 * np.asarray(u) / t + 0.1 * np.asarray(v) / t, 0.0, 1.0)


class AcmeCamera:
    """ACME test-pattern camera: scans of a linear ramp, any raster, clipped into its field of view."""

    Options = AcmeOptions

    def __init__(self, options: AcmeOptions | None = None) -> None:
        self.options = options or AcmeOptions()
        self._info: CameraInfo | None = None
        self._counter = 0

    def open(self) -> None:
        t = math.tan(math.radians(self.options.tfv_deg) / 2.0)
        self._info = CameraInfo(driver="acmecam", model="ACME test pattern", grid=(3, 3), samples=(100, 100),
                                sample_type=SampleType(self.options.sample_type), tfv_half_tan=(t, t),
                                max_sfv_half_tan=t)

    def close(self) -> None:
        self._info = None

    def describe(self) -> CameraInfo:
        if self._info is None:
            raise CameraError("acmecam: not open")
        return self._info

    def scan(self, request: ScanRequest, timeout_s: float) -> Scan | None:
        info = self._info
        if info is None:
            raise CameraError("acmecam: scan() before open()")
        placed = clip_request(info, request)  # ScanRequestError for a malformed request
        rows, cols = placed.grid
        lines, elements = placed.samples
        (cu, cv), hw = placed.center_tan, placed.half_width_tan
        u = cu - hw + (np.arange(cols * elements) + 0.5) * (2.0 * hw / (cols * elements))
        v = cv - hw + (np.arange(rows * lines) + 0.5) * (2.0 * hw / (rows * lines))
        mosaic = scene(u[None, :], v[:, None], info.tfv_half_tan[0])
        sub = mosaic.reshape(rows, lines, cols, elements).transpose(0, 2, 1, 3)
        st = info.sample_type
        samples = np.ascontiguousarray(np.rint(sub * st.full_scale) if st is not SampleType.F32 else sub,
                                       dtype=st.dtype)
        self._counter += 1
        return Scan(request=placed, frame_counter=self._counter, t_exposure_us=request.t_request_us,
                    subframes=samples)


class BrokenCamera(AcmeCamera):
    """ACME prototype whose description claims a scan wider than its field of view."""

    def describe(self) -> CameraInfo:
        info = super().describe()
        return CameraInfo(info.driver, info.model, info.grid, info.samples, info.sample_type,
                          info.tfv_half_tan, 2.0 * info.tfv_half_tan[0])


class NoScanCamera:
    """ACME stub that forgot scan()."""

    Options = AcmeOptions

    def __init__(self, options: AcmeOptions | None = None) -> None:
        self.options = options

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def describe(self) -> CameraInfo:
        raise CameraError("acmenoscan: nothing to describe")


@contextlib.contextmanager
def rig(workdir):
    """The contract rig: the device needs nothing set up; its ramp gives the subframe means."""

    def means(request: ScanRequest):
        rows, cols = request.grid
        (cu, cv), hw = request.center_tan, request.half_width_tan
        uc = cu - hw + (np.arange(cols) + 0.5) * (2.0 * hw / cols)
        vc = cv - hw + (np.arange(rows) + 0.5) * (2.0 * hw / rows)
        return scene(uc[None, :], vc[:, None], math.tan(math.radians(60.0) / 2.0))

    yield ContractRig(options={}, expected_means=means, mean_tolerance=1e-4)
'''

BACKEND = '''
"""A PEP 517 backend of the package's own: the wheel is the package and its metadata, zipped."""

import base64
import hashlib
import zipfile
from pathlib import Path

NAME, VERSION = "acme_avgs_camera", "1.0"
DIST = f"{NAME}-{VERSION}.dist-info"
METADATA = f"Metadata-Version: 2.1\\nName: acme-avgs-camera\\nVersion: {VERSION}\\nRequires-Dist: avgs\\n"
WHEEL = "Wheel-Version: 1.0\\nGenerator: acme-backend\\nRoot-Is-Purelib: true\\nTag: py3-none-any\\n"


def _record_line(name, data):
    digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
    return f"{name},sha256={digest},{len(data)}"


def build_wheel(wheel_directory, config_settings=None, metadata_directory=None):
    root = Path(__file__).parent
    files = {f"{NAME}/{p.name}": p.read_bytes() for p in sorted((root / NAME).glob("*.py"))}
    files[f"{DIST}/METADATA"] = METADATA.encode()
    files[f"{DIST}/WHEEL"] = WHEEL.encode()
    files[f"{DIST}/entry_points.txt"] = (root / "entry_points.txt").read_bytes()
    record = [_record_line(n, d) for n, d in files.items()] + [f"{DIST}/RECORD,,"]
    files[f"{DIST}/RECORD"] = ("\\n".join(record) + "\\n").encode()
    name = f"{NAME}-{VERSION}-py3-none-any.whl"
    with zipfile.ZipFile(Path(wheel_directory) / name, "w", zipfile.ZIP_DEFLATED) as z:
        for n, d in files.items():
            z.writestr(n, d)
    return name
'''

ENTRY_POINTS = '''
[avgs.camera_drivers]
acmecam = acme_avgs_camera:AcmeCamera
acmebroken = acme_avgs_camera:BrokenCamera
acmenoscan = acme_avgs_camera:NoScanCamera

[avgs.camera_driver_rigs]
acmecam = acme_avgs_camera:rig
acmebroken = acme_avgs_camera:rig
'''

VENDOR_TEST = '''
def test_avgs_camera_contract(avgs_camera_clause):
    avgs_camera_clause.run()
'''


@dataclass(frozen=True)
class Vendor:
    """The venv with the driver package installed, and a working directory outside the checkout."""

    python: Path
    workdir: Path
    package: Path
    env: dict[str, str]

    def run(self, *args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
        return subprocess.run([str(self.python), *args], cwd=self.workdir, env=self.env, capture_output=True,
                              text=True, timeout=timeout_s, check=False)

    def avgs(self, *args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
        return self.run("-m", "hil", *args, timeout_s=timeout_s)


def _write_package(root: Path) -> None:
    (root / "acme_avgs_camera").mkdir(parents=True)
    (root / "acme_avgs_camera" / "__init__.py").write_text(textwrap.dedent(DRIVER_MODULE))
    (root / "acme_backend.py").write_text(textwrap.dedent(BACKEND))
    (root / "entry_points.txt").write_text(textwrap.dedent(ENTRY_POINTS).lstrip())
    (root / "pyproject.toml").write_text(textwrap.dedent('''
        [build-system]
        requires = []
        build-backend = "acme_backend"
        backend-path = ["."]
    '''))
    (root / "tests").mkdir()
    (root / "tests" / "test_contract.py").write_text(textwrap.dedent(VENDOR_TEST))


@pytest.fixture(scope="module")
def vendor(tmp_path_factory: pytest.TempPathFactory, avgs_cache_dir: Path) -> Iterator[Vendor]:
    root = tmp_path_factory.mktemp("vendor")
    package = root / "acme-avgs-camera"
    _write_package(package)
    wheels = root / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-index", "--no-build-isolation",
                    "-w", str(wheels), str(package)], check=True, capture_output=True, timeout=120)
    (wheel,) = wheels.glob("acme_avgs_camera-*.whl")
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    # the new venv sees this one's packages (avgs, numpy, zenoh, pip, pytest) after its own
    (site / "parent_env.pth").write_text(f"import site; site.addsitedir({sysconfig.get_paths()['purelib']!r})\n")
    subprocess.run([str(python), "-m", "pip", "install", "--no-deps", "--no-index", "--ignore-installed",
                    str(wheel)], check=True, capture_output=True, timeout=120)
    workdir = root / "elsewhere"
    workdir.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AVGS_CAMERA_SPEC")}
    env["AVGS_CACHE_DIR"] = str(avgs_cache_dir)
    yield Vendor(python, workdir, package, env)


def _one_line_error(proc: subprocess.CompletedProcess[str]) -> str:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    return lines[0]


def test_the_package_is_installed_apart_from_the_checkout(vendor: Vendor) -> None:
    proc = vendor.run("-c", "import acme_avgs_camera, sys; print(acme_avgs_camera.__file__); "
                            "print([p for p in sys.path if p.startswith(" + repr(str(REPO)) + ")])")
    where, checkout_paths = proc.stdout.strip().splitlines()
    assert str(vendor.python.parents[1]) in where and checkout_paths == "[]"
    listed = vendor.avgs("drivers", "--json", "acmecam")
    assert listed.returncode == 0, listed.stderr
    (entry,) = json.loads(listed.stdout)
    assert entry["distribution"] == "acme-avgs-camera" and {o["name"] for o in entry["options"]} == {
        "tfv_deg", "sample_type"}


def test_avgs_drivers_check_passes_the_vendor_driver(vendor: Vendor) -> None:
    proc = vendor.avgs("drivers", "--check", "acmecam")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "acmecam: passes the contract (11 passed, 0 failed, 1 skipped)" in proc.stdout
    assert "FAIL" not in proc.stdout


def test_the_installed_pytest_plugin_runs_the_contract_in_the_vendor_s_own_tests(vendor: Vendor) -> None:
    proc = vendor.run("-m", "pytest", "-p", "avgs_fsw.camera.pytest_plugin", "--avgs-camera-driver", "acmecam",
                      "-q", "-p", "no:cacheprovider", str(vendor.package / "tests"), timeout_s=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "11 passed, 1 skipped" in proc.stdout, proc.stdout


def test_a_driver_breaking_the_contract_fails_the_check_naming_the_clause(vendor: Vendor) -> None:
    proc = vendor.avgs("drivers", "--check", "acmebroken")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "FAIL  describe_is_consistent: max_sfv_half_tan" in proc.stdout
    assert "acmebroken: FAILS the contract" in proc.stdout


def test_a_driver_breaking_the_contract_is_refused_at_start(vendor: Vendor) -> None:
    out = vendor.workdir / "refused"
    line = _one_line_error(vendor.avgs("sil", "--camera", "acmebroken", "--out", str(out), "--gcs", "none"))
    assert "contract clause describe_is_consistent" in line and "acmebroken" in line
    assert not out.exists()  # refused before the run directory or any program
    line = _one_line_error(vendor.avgs("fsw", "--mavlink", "udpout:127.0.0.1:9", "--camera", "acmenoscan"))
    assert "contract clause driver_satisfies_the_protocol" in line and "scan()" in line


def test_the_vendor_driver_flies_a_landing_with_avgs_sil(vendor: Vendor) -> None:
    out = vendor.workdir / "run"
    proc = vendor.avgs("sil", "--camera", "acmecam:tfv_deg=60", "--set", "surface.spacing_m=0.25", "--out", str(out),
                       "--gcs", "none", "--no-plots", "--timeout", "200", timeout_s=260)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verdict"] in ("safe", "unsafe") and summary["camera"] == "acmecam:tfv_deg=60"
    sim = json.loads((out / "sim.json").read_text())
    assert sim["end"] == "touchdown" and sim["frames_served"] == 0  # every scan came from the vendor's device
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    used = [e for e in events if e.get("kind") == "cycle" and e.get("scan_frame") is not None]
    decisions = [e for e in events if e.get("kind") == "event" and e.get("event") == "decision"]
    assert len(used) >= 10 and len(decisions) >= 10
    assert "decision:" in (out / "fsw.log").read_text()  # the flight software said each one
