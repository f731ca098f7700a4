"""Numerical robustness of the photon tracer: extreme parameters, long runs, reproducibility,
refusal of invalid scenes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines.phase import HenyeyGreenstein, TabulatedPhase, phase_grid
from phasecat.pipelines.photon import Medium, SlabScene, simulate
from phasecat.pipelines.photon.opencl import KERNEL_PATH, get_runtime, run_opencl
from tests.support.photon import energy_balance, pull, require_opencl


@pytest.fixture(scope="module", autouse=True)
def _opencl(opencl_device: str) -> None:
    require_opencl()


def _check_finite_and_energy(scene: SlabScene, bt, label: str) -> None:
    assert np.all(np.isfinite(bt.scalars)) and np.all(np.isfinite(bt.radial)), f"{label}: non-finite tally"
    assert np.all(bt.scalars >= 0) and np.all(bt.radial >= 0), f"{label}: negative tally"
    e, s = energy_balance(bt, scene.specular_reflectance)
    # Russian roulette conserves energy in expectation only: R + T + A = 1 within statistics.
    assert abs(e - 1.0) < 5 * s + 1e-6, f"{label}: energy {e} ± {s}"


@pytest.mark.parametrize("g", [-0.99, 0.0, 0.9, 0.999])
def test_extreme_parameters_conserve_energy(g: float) -> None:
    for tau in (1e-4, 1.0, 50.0):
        for albedo in (0.0, 0.5, 1.0):
            # diffusive thick conservative slabs take ~τ² events per photon: fewer photons there
            n = 20_000 if (tau == 50.0 and albedo == 1.0 and g < 0.9) else 100_000
            scene = SlabScene(depth_mm=2.0, media=(Medium("G", tau / 2.0, albedo * tau / 2.0, f"hg:{g}"),),
                              bins=16, r_max_mm=4.0)
            bt = run_opencl(scene, scene.media[0], photons=n, seed=2)
            label = f"g={g} tau={tau} albedo={albedo}"
            assert bt.total_photons == n, label
            _check_finite_and_energy(scene, bt, label)
            tu = bt.scalar("unscattered_transmittance")
            assert abs(pull(tu.value, tu.stderr + 1e-12, math.exp(-tau))) < 4.5, f"{label}: Tu {tu}"
            if albedo == 0.0:
                assert bt.scalar("diffuse_reflectance").value == 0.0, label


def test_tabulated_phase_with_1e6_dynamic_range() -> None:
    # HG(0.99) as a table: p(0)/p(π) = ((1+g)/(1−g))³ ≈ 7.9e6.  The tabulated path must reproduce the
    # analytic HG path statistically.
    hg = HenyeyGreenstein(0.99)
    theta = phase_grid(0.99)
    values = hg.pdf(theta)
    assert values.max() / values.min() > 1e6
    table = TabulatedPhase(theta, values)
    kw = dict(depth_mm=1.0, bins=16, r_max_mm=2.0)
    s_tab = SlabScene(media=(Medium("G", 5.0, 4.5, table),), **kw)
    s_hg = SlabScene(media=(Medium("G", 5.0, 4.5, hg),), **kw)
    a = run_opencl(s_tab, s_tab.media[0], photons=300_000, seed=4)
    b = run_opencl(s_hg, s_hg.media[0], photons=300_000, seed=5)
    _check_finite_and_energy(s_tab, a, "table")
    for t in ("diffuse_reflectance", "diffuse_transmittance", "absorbed"):
        ta, tb = a.scalar(t), b.scalar(t)
        assert abs(pull(ta.value, ta.stderr, tb.value, tb.stderr)) < 4, f"{t}: table {ta} vs HG {tb}"


@pytest.mark.slow
def test_hundred_million_photons() -> None:
    # ≥ 1e8 photons in one run: exact photon count, no overflow of the fixed-point tallies, the MCML
    # reference values within 3 stderr (≈ 2.4e-5 for Rd: float32 kernel arithmetic is adequate).
    n = 100_000_000
    scene = SlabScene(depth_mm=0.2, media=(Medium("G", 10.0, 9.0, "hg:0.75"),), bins=50, r_max_mm=1.0)
    bt = run_opencl(scene, scene.media[0], photons=n, seed=123)
    assert bt.total_photons == n
    _check_finite_and_energy(scene, bt, "1e8")
    rd = bt.scalar("diffuse_reflectance")
    tt = bt.scalar("unscattered_transmittance").value + bt.scalar("diffuse_transmittance").value
    assert abs(pull(rd.value, rd.stderr, 0.0973947)) < 3, rd
    assert abs(tt - 0.6609577) < 3 * 4e-5, tt
    # radial tally adds up to the transmitted power inside r_max (no lost counts)
    assert float(bt.radial.sum()) <= float(bt.scalars[:, 1:3].sum()) * (1 + 1e-12)


def test_same_seed_same_result_regardless_of_work_group_size() -> None:
    scene = SlabScene(depth_mm=0.5, media=(Medium("G", 4.0, 3.6, "hg:0.8"),), n_medium=1.33, bins=12, r_max_mm=1.0)
    rt = get_runtime()
    runs = []
    for wg in (1, 2, 8):
        if rt.work_items % wg:
            continue
        runs.append(run_opencl(scene, scene.media[0], photons=200_000, seed=9, work_group_size=wg))
    assert len(runs) >= 2
    for r in runs[1:]:
        assert np.array_equal(r.photons, runs[0].photons)
        assert np.array_equal(r.scalars, runs[0].scalars)
        assert np.array_equal(r.radial, runs[0].radial)
    # a different seed gives different numbers; the same seed again the same
    again = run_opencl(scene, scene.media[0], photons=200_000, seed=9, work_group_size=1)
    other = run_opencl(scene, scene.media[0], photons=200_000, seed=10, work_group_size=1)
    assert np.array_equal(again.scalars, runs[0].scalars)
    assert not np.array_equal(other.scalars, runs[0].scalars)


def test_results_depend_on_photon_index_not_on_launch_geometry() -> None:
    # More work-items (so each photon index lands in another lane and launch) → identical photon set,
    # identical integer tallies.  The batch of a photon is its index mod NBATCH (64), so errors match too.
    scene = SlabScene(depth_mm=0.2, media=(Medium("G", 10.0, 9.0, "hg:0.75"),), bins=10, r_max_mm=0.5)
    rt = get_runtime()
    a = run_opencl(scene, scene.media[0], photons=100_000, seed=1)
    b = run_opencl(scene, scene.media[0], photons=100_000, seed=1, work_items=rt.work_items * 2)
    assert np.array_equal(a.scalars, b.scalars) and np.array_equal(a.radial, b.radial)
    assert a.scalar("diffuse_reflectance") == b.scalar("diffuse_reflectance")


@pytest.mark.parametrize("lanes", [1, 4, 16])
def test_vector_philox_matches_random123(lanes: int) -> None:
    import pyopencl as cl

    rt = get_runtime()
    vec = "" if lanes == 1 else str(lanes)
    src = (
        f"#define VW {lanes}\n" + KERNEL_PATH.read_text() + """
#include <pyopencl-random123/philox.cl>
__kernel void check(__global uint *out) {
    uint g = get_global_id(0);
    uint a[4][VW];
    for (int l = 0; l < VW; ++l) {
        uint i = g * VW + l;
        a[0][l] = i * 2654435761u; a[1][l] = i; a[2][l] = ~i; a[3][l] = 7u;
        philox4x32_ctr_t c = {{a[0][l], a[1][l], a[2][l], a[3][l]}};
        philox4x32_key_t k = {{0x12345678u, 0x9abcdef0u}};
        philox4x32_ctr_t r = philox4x32(c, k);
        for (int j = 0; j < 4; ++j) out[8 * i + j] = r.v[j];
    }
    VU v0 = VLOAD(0, a[0]), v1 = VLOAD(0, a[1]), v2 = VLOAD(0, a[2]), v3 = VLOAD(0, a[3]);
    philox10(&v0, &v1, &v2, &v3, 0x12345678u, 0x9abcdef0u);
    VSTORE(v0, 0, a[0]); VSTORE(v1, 0, a[1]); VSTORE(v2, 0, a[2]); VSTORE(v3, 0, a[3]);
    for (int l = 0; l < VW; ++l)
        for (int j = 0; j < 4; ++j) out[8 * (g * VW + l) + 4 + j] = a[j][l];
}
""")
    inc = str(Path(cl.__file__).resolve().parent / "cl")
    prg = cl.Program(rt.context, src).build(options=["-I", inc])
    n = 256
    out = np.zeros(8 * n, np.uint32)
    buf = cl.Buffer(rt.context, cl.mem_flags.WRITE_ONLY, out.nbytes)
    cl.Kernel(prg, "check")(rt.queue, (n // lanes,), None, buf)
    cl.enqueue_copy(rt.queue, out, buf)
    out = out.reshape(n, 8)
    assert np.array_equal(out[:, :4], out[:, 4:]), f"vector Philox ({vec or 'scalar'}) differs from Random123"
    assert len(np.unique(out[:, 0])) == n


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: Medium("G", 1.0, 1.5, "hg:0.5"), "exceeds sigma_t"),
        (lambda: Medium("G", -1.0, 0.0, "hg:0.5"), "sigma_t"),
        (lambda: SlabScene(depth_mm=0.0, media=(Medium("G", 1.0, 0.5, "hg:0.5"),)), "depth_mm"),
        (lambda: SlabScene(depth_mm=-2.0, media=(Medium("G", 1.0, 0.5, "hg:0.5"),)), "depth_mm"),
        (lambda: Medium("G", 1.0, 0.5, "hg:1.0"), "|g| < 1"),
        (lambda: Medium("G", 1.0, 0.5, "hg:-1.2"), "|g| < 1"),
        (lambda: Medium("G", 1.0, 0.5, TabulatedPhase([], [])), "at least 2"),
        (lambda: SlabScene(depth_mm=1.0, media=()), "media is empty"),
        (lambda: SlabScene(depth_mm=1.0, media=(Medium("G", 1.0, 0.5, "hg:0.5"),), n_medium=0.5), "n_medium"),
        (lambda: SlabScene(depth_mm=1.0, media=(Medium("G", 1.0, 0.5, "hg:0.5"),), bins=0), "bins"),
        (lambda: Medium("G", float("nan"), 0.5, "hg:0.5"), "finite"),
    ],
)
def test_invalid_scenes_are_refused_with_a_clear_message(build, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("|", r"\|")):
        build()


def test_invalid_run_options_are_refused_before_any_kernel_runs() -> None:
    from phasecat.pipelines.photon import opencl as engine

    scene = SlabScene(depth_mm=1.0, media=(Medium("G", 1.0, 0.5, "hg:0.5"),))
    built = dict(engine._programs)
    with pytest.raises(ValueError, match="photons"):
        simulate(scene, photons=0)
    with pytest.raises(ValueError, match="target_rel_error"):
        simulate(scene, photons=10, target_rel_error=-1.0)
    with pytest.raises(ValueError, match="engine"):
        simulate(scene, photons=10, engine="fast")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="matched boundaries"):
        simulate(SlabScene(depth_mm=1.0, media=scene.media, n_medium=1.33), photons=10, engine="analytic")
    assert engine._programs == built
