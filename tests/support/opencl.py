"""The ``opencl_device`` fixture (registered for every tier by ``tests/conftest.py``)."""

from __future__ import annotations

import pytest


def _opencl_devices() -> list[tuple[str, str]]:
    """(``PHASECAT_OPENCL_DEVICE`` value, test id) of every OpenCL device that builds kernels here, e.g. both
    PoCL builds (Debian's pocl-opencl-icd and pip's pocl-binary-distribution) where both work.  A device that
    lists but cannot build (pip's PoCL 3.0-rc2 on AMD Zen-4) is left out; with none working the id is
    ``no-device`` and the tests' ``require_opencl()`` fails under CI with the devices' reasons."""
    try:
        from phasecat.pipelines.photon.opencl import working_devices

        devices = working_devices()
    except Exception:  # no ICD loader or no platform: the tests' require_opencl() reports it
        return [("", "no-device")]
    out = []
    for dev in devices:
        words = dev.description.partition(" | ")[0].replace("(", " ").replace(")", " ").split()
        build = f"pocl-{words[words.index('PoCL') + 1]}" if "PoCL" in words[:-1] else words[0].lower()
        out.append((dev.selector, f"{dev.selector}-{build}"))
    return out or [("", "no-device")]


_DEVICES = _opencl_devices()


@pytest.fixture(scope="module", params=[d for d, _ in _DEVICES], ids=[i for _, i in _DEVICES])
def opencl_device(request: pytest.FixtureRequest):  # type: ignore[no-untyped-def]
    """Run an OpenCL test module once per device: select it for this process (and CLI subprocesses)."""
    from phasecat.pipelines.photon import opencl

    with pytest.MonkeyPatch.context() as mp:
        if request.param:
            mp.setenv(opencl.DEVICE_ENV, request.param)
        with opencl._lock:
            opencl._runtime = None  # the next get_runtime() opens the selected device
        yield request.param
        with opencl._lock:
            opencl._runtime = None
