"""Mitsuba, imported and its variant chosen on first use, per process, never at import.

``PHASECAT_MITSUBA_VARIANT`` names a variant; unset (``auto``) it is ``llvm_ad_rgb`` where a libLLVM of
version ≥ 16 is installed (Debian's ``libllvm19``; the LLVM variants crash with Debian 12's default
libLLVM 14/15, so Dr.Jit is pointed at the newer library through ``DRJIT_LIBLLVM_PATH``), and
``scalar_rgb`` otherwise or when the LLVM backend fails to start; a preview says which (``variant``,
``renderer``).  ``PHASECAT_RENDER_THREADS`` caps the thread pool (default: every core) when several
worker processes share a machine.
"""

from __future__ import annotations

import os
import re
import threading
from pathlib import Path
from typing import Any

#: Bumped whenever the same inputs would give a different image (scenes, lights, tabulation).
RENDERER_VERSION = "3"

_VARIANT_ENV = "PHASECAT_MITSUBA_VARIANT"
_THREADS_ENV = "PHASECAT_RENDER_THREADS"
_LLVM_ENV = "DRJIT_LIBLLVM_PATH"
#: ``auto``: Mitsuba's LLVM variant where a usable libLLVM is installed, else the scalar one
_AUTO = "auto"
_LLVM_VARIANT = "llvm_ad_rgb"
_SCALAR_VARIANT = "scalar_rgb"
#: oldest libLLVM major version Dr.Jit's LLVM backend is used with (Debian 12's default 14 and 15 crash it)
LLVM_MIN_MAJOR = 16
_LIB_DIRS = (
    "/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib", "/usr/local/lib",
)
_LLVM_NAME = re.compile(r"libLLVM(?:-|\.so\.)(\d+)(?:[.\w]*)")
_mi_lock = threading.Lock()
_mi_module: Any = None
_mi_requested: str | None = None  # what the environment asked for when the variant was chosen
_variant_notes: list[str] = []  # why a requested variant was not used


def find_libllvm() -> str | None:
    """A libLLVM that Dr.Jit's LLVM backend can use: ``DRJIT_LIBLLVM_PATH`` if set (and a file), else the
    newest ``libLLVM`` of major version ≥ :data:`LLVM_MIN_MAJOR` in the system library folders, else None."""
    explicit = os.environ.get(_LLVM_ENV, "").strip()
    if explicit:
        return explicit if Path(explicit).is_file() else None
    best: tuple[int, str] | None = None
    for folder in _LIB_DIRS:
        try:
            names = sorted(os.listdir(folder))
        except OSError:
            continue
        for name in names:
            m = _LLVM_NAME.fullmatch(name)
            if m is None or int(m.group(1)) < LLVM_MIN_MAJOR:
                continue
            path = os.path.realpath(os.path.join(folder, name))
            if os.path.isfile(path) and (best is None or int(m.group(1)) > best[0]):
                best = (int(m.group(1)), path)
    return None if best is None else best[1]


def requested_variant() -> str:
    """What ``PHASECAT_MITSUBA_VARIANT`` asks for: a Mitsuba RGB variant, or ``auto`` (unset)."""
    return os.environ.get(_VARIANT_ENV, "").strip() or _AUTO


def mitsuba_variant() -> str:
    """The Mitsuba variant this process renders (or will render) with.

    ``PHASECAT_MITSUBA_VARIANT`` names one; unset (or ``auto``), it is ``llvm_ad_rgb`` where
    :func:`find_libllvm` finds a usable libLLVM and ``scalar_rgb`` otherwise — and ``scalar_rgb`` when the
    LLVM variant was tried in this process and failed.
    """
    requested = requested_variant()
    if _mi_module is not None and _mi_requested == requested:
        return str(_mi_module.variant())
    if requested != _AUTO:
        return requested
    return _LLVM_VARIANT if find_libllvm() is not None else _SCALAR_VARIANT


def variant_notes() -> tuple[str, ...]:
    """Why this process does not render with the variant it asked for (empty when it does)."""
    return tuple(_variant_notes)


def _probe_llvm(mi: Any) -> None:
    """Compile and run one tiny kernel: a broken LLVM backend fails here, not in the first render."""
    import drjit as dr

    x = mi.Float(1.0) + mi.Float(2.0)
    dr.eval(x)
    if float(x[0]) != 3.0:
        raise RuntimeError("the LLVM backend computed 1 + 2 wrongly")


def _mi() -> Any:
    """Import Mitsuba and select the variant, once per process (safe to call after a fork)."""
    global _mi_module, _mi_requested
    with _mi_lock:
        requested = requested_variant()
        if requested != _AUTO and not requested.endswith("_rgb"):
            raise ValueError(
                f"{_VARIANT_ENV} = {requested!r}: the preview renderer needs an RGB variant "
                "(scalar_rgb, llvm_ad_rgb, cuda_ad_rgb) or 'auto'"
            )
        import mitsuba as mi

        if _mi_module is not None and _mi_requested == requested and mi.variant() is not None:
            return mi
        if requested == _AUTO:
            candidates = [_LLVM_VARIANT, _SCALAR_VARIANT] if find_libllvm() is not None else [_SCALAR_VARIANT]
        else:
            if requested not in mi.variants():
                raise ValueError(f"{_VARIANT_ENV} = {requested!r} is not one of Mitsuba's variants {mi.variants()}")
            candidates = [requested]
        notes: list[str] = []
        for variant in candidates:
            if variant not in mi.variants():
                notes.append(f"Mitsuba has no {variant} variant")
                continue
            if variant.startswith("llvm"):
                lib = find_libllvm()
                if lib is not None and not os.environ.get(_LLVM_ENV):
                    # point Dr.Jit at the new library before its LLVM backend starts (not the old default)
                    os.environ[_LLVM_ENV] = lib
            try:
                if mi.variant() != variant:
                    mi.set_variant(variant)
                if variant.startswith("llvm"):
                    _probe_llvm(mi)
            except Exception as exc:  # Dr.Jit raises several types for a missing or broken backend
                if requested != _AUTO:
                    raise RuntimeError(f"{_VARIANT_ENV} = {requested!r} cannot start: {exc}") from exc
                notes.append(f"{variant} unavailable ({str(exc).splitlines()[0][:160]}): rendered with {_SCALAR_VARIANT}")
                continue
            break
        threads = os.environ.get(_THREADS_ENV, "").strip()
        if threads:
            # several render processes on one machine: give each its share of the cores
            if not threads.isdigit() or int(threads) < 1:
                raise ValueError(f"{_THREADS_ENV} = {threads!r} must be a positive integer")
            import drjit as dr

            dr.set_thread_count(int(threads))
        _variant_notes[:] = notes
        _mi_module = mi
        _mi_requested = requested
        return mi


def renderer_name(max_depth: int, rr_depth: int | None = None) -> str:
    """What renders a preview, in words: Mitsuba's version and variant, the integrator's path depths and
    :data:`RENDERER_VERSION` (the PNG's ``Software`` and the result's ``renderer``)."""
    import mitsuba as mi

    rr = "" if rr_depth is None else f" rr_depth={rr_depth}"
    return f"mitsuba {mi.__version__} {mitsuba_variant()} volpath max_depth={max_depth}{rr} (phasecat render {RENDERER_VERSION})"
