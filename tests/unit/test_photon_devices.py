"""OpenCL device choice: every device is probed by building a kernel, and only working ones are used.

pip's PoCL 3.0-rc2 lists AMD Zen-4 CPUs but fails every build (``unknown target CPU 'generic'``); such a
device must be skipped with its reason, refused with that reason when named explicitly, and never
chosen.  The pure selection logic is tested on constructed statuses, the probe on this machine's devices.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from phasecat.pipelines.photon import opencl
from phasecat.pipelines.photon.opencl import DeviceStatus, OpenCLDeviceError
from tests.support.photon import require_opencl

PHASECAT = str(Path(sys.executable).parent / "phasecat")
GOOD = DeviceStatus(0, 0, "Portable Computing Language (OpenCL 3.0 PoCL 3.1+debian Linux) | pthread-cpu", True)
BAD = DeviceStatus(1, 0, "Portable Computing Language (OpenCL 3.0 PoCL 3.0-rc2 Linux) | pthread-cpu", False,
                   "error: unknown target CPU 'generic'")


def test_a_named_broken_device_is_refused_with_its_build_error() -> None:
    with pytest.raises(OpenCLDeviceError, match=r"'1:0' selects .*3\.0-rc2.* cannot build kernels: "
                                                r"error: unknown target CPU 'generic'"):
        opencl._selected("1:0", [GOOD, BAD])
    with pytest.raises(OpenCLDeviceError, match="cannot build kernels"):
        opencl._selected("rc2", [GOOD, BAD])


def test_a_substring_prefers_a_working_device_and_indices_select_exactly() -> None:
    assert opencl._selected("portable", [BAD, GOOD]) is GOOD
    assert opencl._selected("0:0", [GOOD, BAD]) is GOOD
    with pytest.raises(OpenCLDeviceError, match="no such platform:device"):
        opencl._selected("7:3", [GOOD, BAD])
    with pytest.raises(OpenCLDeviceError, match="matches no device"):
        opencl._selected("nvidia", [GOOD, BAD])


def test_no_working_device_names_every_broken_one() -> None:
    text = opencl._no_device_message([BAD])
    assert "1:0" in text and "unknown target CPU 'generic'" in text and "pocl-opencl-icd" in text
    assert "no OpenCL device found" in opencl._no_device_message([])


def test_a_build_log_is_cut_to_the_compiler_error_line() -> None:
    log = ("clBuildProgram failed: BUILD_PROGRAM_FAILURE - clBuildProgram failed: BUILD_PROGRAM_FAILURE\n\n"
           "Build on <pyopencl.Device 'pthread-AMD EPYC'>:\n\nerror: unknown target CPU 'generic'\n(options: -I x)")
    assert opencl._one_line(RuntimeError(log)) == "error: unknown target CPU 'generic'"
    assert opencl._one_line(RuntimeError("")) == "RuntimeError"


def test_this_machine_has_a_working_device_and_the_runtime_opens_it() -> None:
    require_opencl()
    statuses = opencl.probe_devices()
    working = opencl.working_devices()
    assert working and all(s.works for s in working)
    assert all(s.error and "\n" not in s.error for s in statuses if not s.works)
    if not os.environ.get(opencl.DEVICE_ENV):
        assert opencl.chosen_device() == working[0]
        assert opencl.get_runtime().description == working[0].description


def _cli(*args: str, device: str | None) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != opencl.DEVICE_ENV}
    if device is not None:
        env[opencl.DEVICE_ENV] = device
    return subprocess.run([PHASECAT, *args], env=env, text=True, capture_output=True, timeout=300)


def test_devices_command_lists_devices_and_the_choice() -> None:
    require_opencl()
    out = _cli("devices", "--json", device=None)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    chosen = [d for d in report["devices"] if d["selector"] == report["chosen"]]
    assert len(chosen) == 1 and chosen[0]["works"]
    assert all(d["error"] for d in report["devices"] if not d["works"])
    text = _cli("devices", device=None).stdout
    assert f"chosen: {report['chosen']} (the best working device)" in text


def test_a_missing_device_is_one_line_on_the_command_line() -> None:
    out = _cli("devices", device="9:9")
    assert out.returncode == 1 and "no device chosen: PHASECAT_OPENCL_DEVICE='9:9'" in out.stdout
    sim = _cli("simulate", "--depth-mm", "1", "--sigma-t", "1", "--sigma-s", "0.9", "--photons", "1000",
               device="9:9")
    assert sim.returncode == 2, sim.stderr
    lines = sim.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("phasecat simulate: error: PHASECAT_OPENCL_DEVICE='9:9'")
    assert "Traceback" not in sim.stderr
