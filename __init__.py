"""Phasecat: non-parametric scattering phase functions of liquids from one camera image.

The installed package is one namespace: :mod:`phasecat.schemas` (pydantic messages),
:mod:`phasecat.pipelines` (the science, pure functions) and :mod:`phasecat.services` (the pipeline's
workers, agent and catalogue).  The names below are the small public Python API; importing
``phasecat`` loads none of the heavy dependencies (NumPy, OpenCL, Celery, FastAPI, Mitsuba) until one
of them is used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .pipelines.api import QualityFlagError, extract, simulate, synth_frame

if TYPE_CHECKING:
    from .services.catalogue import client as catalogue

__all__ = ["QualityFlagError", "__version__", "catalogue", "extract", "simulate", "synth_frame"]


def __getattr__(name: str) -> Any:
    # ``phasecat.catalogue.Client`` without importing httpx at ``import phasecat``.
    if name == "__version__":
        from importlib.metadata import version

        return version("phasecat")
    if name == "catalogue":
        from .services.catalogue import client

        return client
    raise AttributeError(f"module 'phasecat' has no attribute {name!r}")
