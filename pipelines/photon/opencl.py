"""OpenCL engine of the photon tracer (kernels in ``pipelines/kernels/photon.cl``).

Device choice (deliberate, reported in every result):

1. ``PHASECAT_OPENCL_DEVICE`` when set: ``"P:D"`` (platform and device indices, as listed by
   :func:`list_devices`) or a case-insensitive substring of ``"<platform> <version> | <device>"``,
   e.g. ``"debian"``, ``"NVIDIA"``, ``"pocl 3.0"``.
2. Otherwise, among the devices that build a small probe kernel (:func:`probe_devices`, once per
   process), a GPU if there is one, else Debian's PoCL (``pocl-opencl-icd``; it ran the scalar kernel
   about 1.45× faster than pip's ``pocl-binary-distribution``), else any other CPU device.  A device
   that lists but cannot build (pip's PoCL 3.0-rc2 on AMD Zen-4 CPUs: ``unknown target CPU
   'generic'``) is skipped with one log line; one named by ``PHASECAT_OPENCL_DEVICE`` is refused with
   its build error.

The context is created lazily, on first use, and again after a fork (a PyOpenCL context must not
cross a fork: Celery prefork workers create their own).  Programs are built once per (context,
build options) and memoised; PoCL keeps the compiled binaries in its on-disk cache as well.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .scene import Medium, SlabScene, phase_kind, phase_table_one_minus_mu
from .tally import DEFAULT_MAX_EVENTS, NBATCH, BatchTallies

__all__ = [
    "DEVICE_ENV",
    "DeviceStatus",
    "OpenCLDeviceError",
    "OpenCLRuntime",
    "broken_devices_summary",
    "chosen_device",
    "get_runtime",
    "list_devices",
    "probe_devices",
    "run_opencl",
    "working_devices",
]

DEVICE_ENV = "PHASECAT_OPENCL_DEVICE"
KERNEL_PATH = Path(__file__).resolve().parent.parent / "kernels" / "photon.cl"

#: Events per lane per launch; with REDUCE_EVERY launches between reductions the 32-bit per-lane
#: fixed-point sums stay below 2^31 (kernel: MAX_EVENTS_BETWEEN_REDUCE = 1024).
STEPS_PER_LAUNCH = 256
MAX_EVENTS_BETWEEN_REDUCE = 1024
#: Photons per kernel run: the kernel's 32-bit local indices need n_run < 2^31.
MAX_RUN_PHOTONS = 1 << 30
#: Kernel constants mirrored here (NT scalar rows, fixed-point scale).
N_SCALAR_ROWS = 7
FIX_SCALE = float(1 << 21)
#: Number of 32-bit state words per lane (kernel NF + NI).
_NF, _NI = 8, 6

log = logging.getLogger(__name__)
_probe_lock = threading.Lock()


def _all_devices() -> list[tuple[int, int, Any, Any]]:
    """(platform index, device index, platform, device) of every OpenCL device; a platform whose
    devices cannot be listed is left out."""
    import pyopencl as cl

    out = []
    for i, p in enumerate(cl.get_platforms()):
        try:
            devs = p.get_devices()
        except cl.Error:
            continue
        out += [(i, j, p, d) for j, d in enumerate(devs)]
    return out


class OpenCLDeviceError(RuntimeError):
    """No OpenCL device can build the tracer's kernels, or ``PHASECAT_OPENCL_DEVICE`` names none that can."""


@dataclass(frozen=True)
class DeviceStatus:
    """One OpenCL device and whether it can build kernels on this machine.

    A platform can list a device and still fail every ``clBuildProgram``: pip's PoCL 3.0-rc2 (LLVM 14)
    does not know AMD Zen-4 CPUs (``unknown target CPU 'generic'``).  Such a device is never chosen.
    """

    platform_index: int
    device_index: int
    description: str
    works: bool
    #: the build error in one line when ``works`` is false
    error: str | None = None

    @property
    def selector(self) -> str:
        """The ``PHASECAT_OPENCL_DEVICE`` value that selects this device."""
        return f"{self.platform_index}:{self.device_index}"


#: A kernel that exercises the compiler's code generation for the device's own CPU target.
_PROBE_SOURCE = "__kernel void probe(__global float *a) { a[get_global_id(0)] = sqrt(a[get_global_id(0)]) * 2.0f; }"
_probed: dict[tuple[int, int, str], DeviceStatus] = {}


def _one_line(error: BaseException) -> str:
    """The most telling line of an OpenCL build error (the compiler's own ``error:`` line if any)."""
    lines = [ln.strip() for ln in str(error).splitlines() if ln.strip()]
    for ln in lines:
        if "error:" in ln:
            return ln[:300]
    return (lines[0] if lines else type(error).__name__)[:300]


def _probe(i: int, j: int, platform: Any, device: Any) -> DeviceStatus:
    import pyopencl as cl

    text = _describe(platform, device)
    key = (i, j, text)
    hit = _probed.get(key)
    if hit is not None:
        return hit
    try:
        ctx = cl.Context([device])
        cl.Program(ctx, _PROBE_SOURCE).build()
        status = DeviceStatus(i, j, text, True)
    except Exception as exc:  # any failure to build means the device cannot run the tracer
        status = DeviceStatus(i, j, text, False, _one_line(exc))
    _probed[key] = status
    return status


def probe_devices() -> list[DeviceStatus]:
    """Every OpenCL device with whether it builds a small kernel (probed once per process).

    Returns
    -------
    list of DeviceStatus
        In platform order; an empty list when no OpenCL platform is installed.
    """
    with _probe_lock:
        return [_probe(i, j, p, d) for i, j, p, d in _all_devices()]


def list_devices() -> list[tuple[int, int, str]]:
    """(platform index, device index, description) of every OpenCL device, working or not."""
    return [(s.platform_index, s.device_index, s.description) for s in probe_devices()]


def working_devices() -> list[DeviceStatus]:
    """The devices that build kernels, best first (the order :func:`get_runtime` chooses in)."""
    import pyopencl as cl

    by_index = {(i, j): (p, d) for i, j, p, d in _all_devices()}

    def rank(s: DeviceStatus) -> tuple[int, int, int, int]:
        p, d = by_index[(s.platform_index, s.device_index)]
        gpu = 0 if d.type & cl.device_type.GPU else 1
        debian = 0 if "debian" in p.version.lower() else 1
        return (gpu, debian, s.platform_index, s.device_index)

    return sorted((s for s in probe_devices() if s.works), key=rank)


def broken_devices_summary() -> list[str]:
    """One line per device that lists but cannot build kernels, e.g. for a CLI's or worker's log."""
    return [f"OpenCL device {s.selector} {s.description} skipped: {s.error}" for s in probe_devices() if not s.works]


def _describe(platform: Any, device: Any) -> str:
    version = " ".join(str(platform.version).split(",")[0].split())
    return f"{platform.name} ({version}) | {device.name}"


def _no_device_message(statuses: list[DeviceStatus]) -> str:
    if not statuses:
        return "no OpenCL device found: install pocl-opencl-icd (Debian) or pocl-binary-distribution"
    broken = "; ".join(f"{s.selector} {s.description}: {s.error}" for s in statuses)
    return f"no OpenCL device can build kernels ({broken}); install Debian's pocl-opencl-icd"


def _selected(want: str, statuses: list[DeviceStatus]) -> DeviceStatus:
    """The device ``PHASECAT_OPENCL_DEVICE=want`` names (a working one first when a substring matches several)."""
    if ":" in want and all(part.strip().isdigit() for part in want.split(":", 1)):
        pi, di = (int(v) for v in want.split(":", 1))
        matches = [s for s in statuses if (s.platform_index, s.device_index) == (pi, di)]
        if not matches:
            raise OpenCLDeviceError(f"{DEVICE_ENV}={want!r}: no such platform:device; available: {list_devices()}")
    else:
        matches = sorted((s for s in statuses if want.lower() in s.description.lower()), key=lambda s: not s.works)
        if not matches:
            raise OpenCLDeviceError(f"{DEVICE_ENV}={want!r} matches no device; available: {list_devices()}")
    chosen = matches[0]
    if not chosen.works:
        raise OpenCLDeviceError(f"{DEVICE_ENV}={want!r} selects {chosen.description}, which cannot build kernels: "
                           f"{chosen.error}")
    return chosen


def chosen_device() -> DeviceStatus:
    """The device :func:`get_runtime` opens: ``PHASECAT_OPENCL_DEVICE``'s, else the best working one.

    Raises
    ------
    OpenCLDeviceError
        When no device builds kernels, or the variable names a device that is missing or cannot build.
    """
    statuses = probe_devices()
    want = os.environ.get(DEVICE_ENV, "").strip()
    if want:
        return _selected(want, statuses)
    working = working_devices()
    if not working:
        raise OpenCLDeviceError(_no_device_message(statuses))
    for line in broken_devices_summary():
        log.info(line)
    return working[0]


def _choose_device() -> Any:
    chosen = chosen_device()
    by_index = {(i, j): d for i, j, _, d in _all_devices()}
    return by_index[(chosen.platform_index, chosen.device_index)]


@dataclass
class OpenCLRuntime:
    """Context, queue and launch geometry of the chosen device (one per process)."""

    context: Any
    queue: Any
    device: Any
    description: str
    lanes: int          # VW: photons per work-item (vector lanes)
    work_items: int     # global size
    pid: int

    @property
    def slots(self) -> int:
        return self.lanes * self.work_items


_runtime: OpenCLRuntime | None = None
_lock = threading.Lock()
_programs: dict[tuple[int, tuple[str, ...]], tuple[Any, Any, Any]] = {}


def get_runtime() -> OpenCLRuntime:
    """The process's OpenCL runtime, created on first call (never at import)."""
    global _runtime
    with _lock:
        if _runtime is not None and _runtime.pid == os.getpid():
            return _runtime
        import pyopencl as cl

        _programs.clear()
        dev = _choose_device()
        ctx = cl.Context([dev])
        queue = cl.CommandQueue(ctx)
        is_cpu = bool(dev.type & cl.device_type.CPU)
        if is_cpu:
            width = int(dev.native_vector_width_float or 4)
            lanes = 16 if width >= 16 else (8 if width >= 8 else 4)
            # Enough work-items for every compute unit, few enough that the tail (lanes that
            # finished their share while others still run) stays short.
            work_items = max(64, 32 * int(dev.max_compute_units))
        else:
            lanes = 1
            work_items = 65536
        work_items = -(-work_items * lanes // NBATCH) * NBATCH // lanes
        _runtime = OpenCLRuntime(ctx, queue, dev, _describe(dev.platform, dev), lanes, work_items, os.getpid())
        log.info("photon tracer on OpenCL device %s (%d lanes × %d work-items)", _runtime.description, lanes,
                 work_items)
        return _runtime


def _program(rt: OpenCLRuntime, defines: dict[str, int]) -> tuple[Any, Any, Any]:
    import pyopencl as cl

    opts = tuple(f"-D{k}={v}" for k, v in sorted(defines.items())) + ("-cl-fast-relaxed-math",)
    key = (int(rt.context.int_ptr), opts)
    hit = _programs.get(key)
    if hit is not None:
        return hit
    inc = str(Path(cl.__file__).resolve().parent / "cl")
    prg = cl.Program(rt.context, KERNEL_PATH.read_text()).build(options=["-I", inc, *opts])
    entry = (prg, cl.Kernel(prg, "mc_steps"), cl.Kernel(prg, "reduce_tallies"))
    _programs[key] = entry
    return entry


def _check_run_args(seed: int, photons: int, first_index: int, max_events: int) -> tuple[int, int, int]:
    seed = int(seed)
    if seed < 0 or seed >= 1 << 64:
        raise ValueError(f"seed = {seed!r} must be in [0, 2^64)")
    photons = int(photons)
    if photons < 1:
        raise ValueError(f"photons = {photons!r} must be ≥ 1")
    if first_index < 0 or first_index + photons >= 1 << 64:
        raise ValueError(f"photon indices {first_index} … {first_index + photons} leave [0, 2^64)")
    max_events = int(max_events)
    if not 1 <= max_events < 1 << 32:
        raise ValueError(f"max_events = {max_events!r} must be in [1, 2^32)")
    return seed, photons, max_events


def _launch_geometry(rt: OpenCLRuntime, lanes: int | None, work_items: int | None,
                     work_group_size: int | None) -> tuple[int, int]:
    """(lanes per work-item, work-items) of one launch, checked against the batch layout."""
    vw = int(lanes or rt.lanes)
    if vw not in (1, 2, 4, 8, 16):
        raise ValueError(f"lanes = {lanes!r} must be 1, 2, 4, 8 or 16")
    nwi = int(work_items or (rt.work_items * rt.lanes // vw))
    nslots = nwi * vw
    if nslots % NBATCH:
        raise ValueError(f"work_items × lanes = {nslots} must be a multiple of {NBATCH}")
    if work_group_size is not None and nwi % int(work_group_size):
        raise ValueError(f"work_items = {nwi} is not a multiple of work_group_size = {work_group_size}")
    return vw, nwi


def _phase_parameters(medium: Medium, kind: int, table_n: int | None) -> tuple[np.ndarray, float, float, float]:
    """(1 − μ sampling table, g1, g2, weight of lobe 1) of the kernel's phase sampler."""
    if kind == 2:
        tab = phase_table_one_minus_mu(medium.phase, table_n or 16385).astype(np.float32)
    else:
        tab = np.zeros(2, np.float32)
    g1 = g2 = 0.0
    lobe_w = 1.0
    if kind == 0:
        g1 = float(medium.phase.g)
    elif kind == 1:
        g1, g2, lobe_w = float(medium.phase.g1), float(medium.phase.g2), float(medium.phase.weight)
        # Degenerate weights make the lobe split divide by zero: fold them into one lobe.
        if lobe_w >= 1.0:
            g2, lobe_w = g1, 0.5
        elif lobe_w <= 0.0:
            g1, lobe_w = g2, 0.5
    return tab, g1, g2, lobe_w


def _launch_until_done(q: Any, knl: Any, red: Any, ist: Any, *, nwi: int, nslots: int, nrows: int, n_run: int,
                       local: tuple[int, ...] | None, reduce_every: int,
                       progress: Callable[[int], None] | None) -> None:
    """Launch the stepping kernel until every photon of this run has left; reduce every ``reduce_every``."""
    import pyopencl as cl

    state = np.empty(2 * nslots, np.uint32)
    slot_ids = np.arange(nslots, dtype=np.int64)
    launches = 0
    chunk = 4
    finished_run = 0
    while True:
        for _ in range(chunk):
            cl.enqueue_nd_range_kernel(q, knl, (nwi,), local)
            launches += 1
            if launches % reduce_every == 0:
                cl.enqueue_nd_range_kernel(q, red, (NBATCH, nrows), None)
        cl.enqueue_copy(q, state, ist)   # rows I_ALIVE, I_NEXT come first
        alive = state[:nslots]
        knext = state[nslots:].astype(np.int64)
        pending = (alive != 0) | (slot_ids + knext * nslots < n_run)
        finished = int(knext.sum() - np.count_nonzero(alive))
        if progress is not None and finished > finished_run:
            progress(finished - finished_run)
        finished_run = finished
        if not pending.any():
            break
        # Predict the launches still needed from the progress so far; finish with short chunks.
        frac = finished / n_run
        if frac > 0:
            predicted = launches * (1.0 - frac) / frac
            chunk = int(min(64, max(1, 0.8 * predicted)))
        else:
            chunk = min(64, chunk * 2)
    if launches % reduce_every:
        cl.enqueue_nd_range_kernel(q, red, (NBATCH, nrows), None)


def _batch_tallies(flat: np.ndarray, *, nrows: int, bins: int, done_total: int) -> BatchTallies:
    raw = flat.reshape(NBATCH, nrows)
    counts = raw[:, 5].astype(np.int64)
    if int(counts.sum()) != done_total:
        raise RuntimeError(f"photon count mismatch: kernel finished {int(counts.sum())}, expected {done_total}")
    weights = raw.astype(np.float64) / FIX_SCALE
    scalars = weights[:, [0, 1, 2, 3, 4, 6]]
    radial = weights[:, N_SCALAR_ROWS:].reshape(NBATCH, 3, bins)
    return BatchTallies(scalars=scalars, radial=radial, photons=counts)


def run_opencl(
    scene: SlabScene,
    medium: Medium,
    *,
    photons: int,
    seed: int,
    first_index: int = 0,
    progress: Callable[[int], None] | None = None,
    # launch-geometry overrides: results never depend on them
    work_group_size: int | None = None, lanes: int | None = None, work_items: int | None = None,
    lockstep_barrier: bool = False,
    table_n: int | None = None,
    max_events: int = DEFAULT_MAX_EVENTS,
) -> BatchTallies:
    """Trace photons ``first_index`` … ``first_index + photons − 1`` of ``medium`` in ``scene``.

    Returns per-batch tally sums (weights per incident photon are obtained by dividing by the
    photon counts).  ``progress(n)`` is called with the number of newly finished photons.
    ``lanes``, ``work_items``, ``work_group_size``, ``lockstep_barrier`` override the launch
    geometry (benchmarks and determinism tests); the physics never depends on them.
    ``max_events``: events per photon after which a photon still in the medium is stopped; its
    weight goes to the ``truncated`` tally.
    """
    import pyopencl as cl

    seed, photons, max_events = _check_run_args(seed, photons, first_index, max_events)
    rt = get_runtime()
    vw, nwi = _launch_geometry(rt, lanes, work_items, work_group_size)
    nslots = nwi * vw
    kind = phase_kind(medium.phase)
    defines = {
        "VW": vw,
        "PHASE_KIND": kind,
        "MATCHED": int(scene.matched),
        "BEAM": scene.beam.code,
        "TANK": scene.tank.code,
        "LOCKSTEP_BARRIER": int(lockstep_barrier),
        "SCREEN_WEIGHT": int(scene.screen_response is not None),
    }
    _, knl, red = _program(rt, defines)
    ctx, q = rt.context, rt.queue
    mf = cl.mem_flags
    bins = scene.bins
    nrows = N_SCALAR_ROWS + 3 * bins
    tab, g1, g2, lobe_w = _phase_parameters(medium, kind, table_n)

    fs = cl.Buffer(ctx, mf.READ_WRITE, size=_NF * nslots * 4)
    ist = cl.Buffer(ctx, mf.READ_WRITE, size=_NI * nslots * 4)
    tal32 = cl.Buffer(ctx, mf.READ_WRITE, size=nrows * nslots * 4)
    tal64 = cl.Buffer(ctx, mf.READ_WRITE, size=nrows * NBATCH * 8)
    table = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=tab)
    # screen response per screen hit, uniform in the incidence cosine (a dummy pair when unused)
    sw = np.asarray(scene.screen_response if scene.screen_response is not None else (1.0, 1.0), np.float32)
    screen_w = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=sw)
    zero32 = np.zeros(1, np.uint32)
    cl.enqueue_fill_buffer(q, tal32, zero32, 0, nrows * nslots * 4)
    cl.enqueue_fill_buffer(q, tal64, np.zeros(1, np.uint64), 0, nrows * NBATCH * 8)

    f32, u32 = np.float32, np.uint32
    sigma_t = max(medium.sigma_t, 1e-20)
    absorb_frac = (medium.sigma_t - medium.sigma_s) / medium.sigma_t if medium.sigma_t > 0 else 0.0
    tank_a, tank_b = scene.tank.extents()
    steps = STEPS_PER_LAUNCH
    reduce_every = max(1, MAX_EVENTS_BETWEEN_REDUCE // steps)
    local = None if work_group_size is None else (int(work_group_size),)

    done_total = 0
    base = int(first_index)
    left = int(photons)
    while left > 0:
        n_run = min(left, MAX_RUN_PHOTONS)
        cl.enqueue_fill_buffer(q, fs, zero32, 0, _NF * nslots * 4)
        cl.enqueue_fill_buffer(q, ist, zero32, 0, _NI * nslots * 4)
        knl.set_args(
            fs, ist, tal32, table, u32(tab.size),
            f32(scene.depth_mm), f32(sigma_t), f32(absorb_frac),
            f32(g1), f32(g2), f32(lobe_w),
            f32(scene.n_above), f32(scene.n_medium), f32(scene.n_below), f32(1.0 - scene.specular_reflectance),
            f32(scene.beam.radius_mm), f32(tank_a), f32(tank_b),
            f32(scene.r_max_mm), u32(bins),
            u32(seed & 0xFFFFFFFF), u32(seed >> 32), u32(base & 0xFFFFFFFF), u32(base >> 32),
            u32(n_run), u32(steps), u32(max_events), screen_w, u32(sw.size),
        )
        red.set_args(tal32, tal64, u32(nrows), u32(nslots), u32(NBATCH), u32(base % NBATCH))
        _launch_until_done(q, knl, red, ist, nwi=nwi, nslots=nslots, nrows=nrows, n_run=n_run, local=local,
                           reduce_every=reduce_every, progress=progress)
        done_total += n_run
        base += n_run
        left -= n_run

    flat = np.empty(NBATCH * nrows, np.uint64)
    cl.enqueue_copy(q, flat, tal64)
    q.finish()
    return _batch_tallies(flat, nrows=nrows, bins=bins, done_total=done_total)
