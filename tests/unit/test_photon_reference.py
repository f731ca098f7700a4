"""The OpenCL kernel (float32) against the NumPy reference tracer (float64), statistically."""

from __future__ import annotations

import numpy as np
import pytest

from phasecat.pipelines.photon import Beam, Medium, SlabScene, Tank
from phasecat.pipelines.photon.opencl import run_opencl
from phasecat.pipelines.photon.reference import run_reference, sample_one_minus_mu
from tests.support.photon import chi2, pull, require_opencl


@pytest.fixture(scope="module", autouse=True)
def _opencl(opencl_device: str) -> None:
    require_opencl()


CONFIGS = {
    "hg-matched": SlabScene(depth_mm=1.0, media=(Medium("G", 1.0, 0.9, "hg:0.8"),), bins=20, r_max_mm=2.0),
    "2hg-cylinder-tophat": SlabScene(
        depth_mm=1.0, media=(Medium("G", 2.0, 1.9, "2hg:0.8,0.9,-0.3"),), beam=Beam("tophat", 0.2),
        tank=Tank("cylinder", radius_mm=1.0), bins=20, r_max_mm=1.0),
    "mismatched-gaussian-box": SlabScene(
        depth_mm=0.5, media=(Medium("G", 3.0, 2.4, "hg:0.5"),), n_above=1.0, n_medium=1.33, n_below=1.5,
        beam=Beam("gaussian", 0.1), tank=Tank("box", half_width_mm=0.8), bins=20, r_max_mm=0.8),
    "mie-table": SlabScene(depth_mm=2.0, media=(Medium("G", 0.5, 0.35, "mie:d=2um,m=1.2,wl=600nm"),), bins=20,
                           r_max_mm=4.0),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_kernel_agrees_with_reference(name: str) -> None:
    scene = CONFIGS[name]
    med = scene.media[0]
    a = run_opencl(scene, med, photons=600_000, seed=5)
    b = run_reference(scene, med, photons=150_000, seed=6)
    names = ["diffuse_reflectance", "unscattered_transmittance", "diffuse_transmittance", "absorbed"]
    if scene.tank.shape != "slab":
        names.append("lost_walls")
    for t in names:
        ta, tb = a.scalar(t), b.scalar(t)
        assert abs(pull(ta.value, ta.stderr, tb.value, tb.stderr)) < 4, f"{name} {t}: kernel {ta} vs reference {tb}"
    ea, sa = a.radial_irradiance(scene.r_edges_mm)
    eb, sb = b.radial_irradiance(scene.r_edges_mm)
    for order in (1, 2):
        x2, dof = chi2(ea[order], sa[order], eb[order], sb[order])
        assert dof > 10
        assert x2 / dof < 1.8, f"{name} order {order}: χ²/dof = {x2 / dof:.2f} over {dof} bins"


def test_table_sampling_reproduces_mean_cosine() -> None:
    # the inverse-CDF table path samples the model's mean cosine (float64 check of the sampler)
    med = Medium("G", 1.0, 1.0, "mie:d=2um,m=1.2,wl=600nm")
    from phasecat.pipelines.photon.scene import phase_table_one_minus_mu

    tab = phase_table_one_minus_mu(med.phase)
    u = (np.arange(400_000) + 0.5) / 400_000
    _, mu = sample_one_minus_mu(med, u, tab)
    assert abs(mu.mean() - med.phase.mean_cosine()) < 2e-4, (mu.mean(), med.phase.mean_cosine())
