"""The public Python API: ``phasecat.extract``, ``phasecat.simulate``, ``phasecat.synth_frame``.

Thin keyword-only wrappers over :mod:`phasecat.pipelines` that take plain numbers (mm, mm⁻¹, seconds)
and return typed results with NumPy arrays.  Heavy modules are imported inside each function so that
``import phasecat`` stays cheap (it must not load NumPy, OpenCL, Celery, FastAPI or Mitsuba).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ..schemas import ExtractionResult
    from .photon import SimulationOutput
    from .synth import SynthFrameSet

#: The colour channels, equal to :data:`phasecat.schemas.CHANNELS` (tests/unit/test_phase_spec.py checks it).
#: Spelled out here because importing ``phasecat.schemas`` loads NumPy, which ``import phasecat`` must not.
_CHANNELS: tuple[str, ...] = ("R", "G", "B")


def _per_channel(name: str, value: float | Sequence[float] | Mapping[str, float], channels: Sequence[str]
                 ) -> dict[str, float]:
    if isinstance(value, Mapping):
        missing = [c for c in channels if c not in value]
        if missing:
            raise ValueError(f"{name} has no value for channel(s) {missing}")
        return {c: float(value[c]) for c in channels}
    if isinstance(value, int | float):
        return {c: float(value) for c in channels}
    values = [float(v) for v in value]
    if len(values) != len(channels):
        raise ValueError(f"{name} = {values!r} must have one value per channel {list(channels)}")
    return dict(zip(channels, values, strict=True))


def extract(
    frames: Sequence[Any],
    *,
    depth_mm: float | None = None,
    pixel_pitch_mm: float | None = None,
    calibration: Any = None,
    sigma_t: float | Sequence[float] | Mapping[str, float] | None = None,
    sigma_s: float | Sequence[float] | Mapping[str, float] | None = None,
    method: str = "inverse",
    channels: Sequence[str] = _CHANNELS,
    ms_correction: str = "auto",
    exposure_times_s: Sequence[float] | None = None,
    dark: Any = None,
    flat: Any = None,
    progress: bool = False,
) -> ExtractionResult:
    """Per-channel phase functions from one capture (one frame or an exposure bracket).

    Parameters
    ----------
    frames : sequence
        RAW file paths, bytes, or CFA mosaics (``numpy`` uint16 arrays) of one capture.
    depth_mm : float, optional
        Liquid depth L above the screen, mm.  Required unless ``calibration`` is given.
    pixel_pitch_mm : float, optional
        One pixel's size on the screen, mm.  Required unless ``calibration`` is given.
    calibration : RigCalibration or path, optional
        A rig calibration (object, or a YAML/JSON file); overrides ``depth_mm`` / ``pixel_pitch_mm``.
    sigma_t, sigma_s : float or per-channel values, optional
        Extinction and scattering coefficients, mm⁻¹.  Without them the phase functions are
        normalised on the sphere and the multiple-scattering correction cannot run.
    method : {"inverse", "exact", "paper"}
        Estimator (``paper`` is the published Eq. 8).
    channels : sequence of {"R", "G", "B"}
    ms_correction : {"auto", "on", "off"}
    exposure_times_s : sequence of float, optional
        Per frame, when arrays are given (RAW files carry their own).
    dark, flat : optional
        Dark frame and flat field of the same sensor.
    progress : bool
        Show progress bars on stderr.

    Returns
    -------
    ExtractionResult
        ``result.channels[i]`` holds θ (radians), p (sr⁻¹, ∫p dω = 1), σ and the measured mask;
        ``result.table(channel)`` returns them as NumPy arrays.

    Examples
    --------
    >>> import phasecat
    >>> capture = phasecat.synth_frame(phase="hg:0.85", depth_mm=50, sigma_t=0.01, sigma_s=0.009,
    ...                                size=(600, 400), pixel_pitch_mm=0.2, exposures_s=[1/500, 1/50, 1/5])
    >>> import pathlib, tempfile
    >>> from phasecat.pipelines.synth import write_frame_set
    >>> written = write_frame_set(pathlib.Path(tempfile.mkdtemp()) / "capture.dng", capture)  # DNG bracket
    >>> result = phasecat.extract(written.frames, depth_mm=50, pixel_pitch_mm=0.2,
    ...                           sigma_t=0.01, sigma_s=0.009, channels=["G"])
    >>> table = result.channels[0]
    >>> table.channel.value, abs(table.g - 0.85) < 0.05          # truth: HG g = 0.85
    ('G', True)
    """
    from ..schemas import (
        ChannelCoefficients,
        EstimatorMethod,
        ExtractionOptions,
        MsCorrection,
        RigCalibration,
    )
    from .extract import extract_frame_set

    if calibration is None:
        if depth_mm is None or pixel_pitch_mm is None:
            raise ValueError("depth_mm and pixel_pitch_mm are required when no calibration is given")
        calibration = RigCalibration(rig_id="python-api", depth_mm=depth_mm, pixel_pitch_mm=pixel_pitch_mm)
    elif not isinstance(calibration, RigCalibration):
        calibration = RigCalibration.from_file(calibration)
    coefficients = None
    if (sigma_t is None) != (sigma_s is None):
        raise ValueError("give both sigma_t and sigma_s, or neither")
    if sigma_t is not None and sigma_s is not None:
        st, ss = _per_channel("sigma_t", sigma_t, channels), _per_channel("sigma_s", sigma_s, channels)
        coefficients = {c: ChannelCoefficients(sigma_t=st[c], sigma_s=ss[c]) for c in channels}
    options = ExtractionOptions(method=EstimatorMethod(method), channels=list(channels),
                                ms_correction=MsCorrection(ms_correction))
    return extract_frame_set(list(frames), calibration=calibration, options=options, coefficients=coefficients,
                             exposure_times_s=exposure_times_s, dark=dark, flat=flat, progress=progress)


def simulate(
    *,
    depth_mm: float,
    sigma_t: float | Sequence[float] | Mapping[str, float],
    sigma_s: float | Sequence[float] | Mapping[str, float],
    phase: Any,
    channels: Sequence[str] = _CHANNELS,
    photons: int = 1_000_000,
    seed: int = 1,
    beam_radius_mm: float = 0.0,
    r_max_mm: float | None = None,
    bins: int = 100,
    backend: str = "opencl",
) -> SimulationOutput:
    """Monte Carlo light transport of a narrow beam through the tank onto the screen.

    Parameters
    ----------
    depth_mm : float
        Liquid depth L, mm.
    sigma_t, sigma_s : float or per-channel values
        mm⁻¹, with 0 ≤ σs ≤ σt.
    phase : str or phase model
        ``"hg:0.9"``, ``"2hg:w,g1,g2"``, ``"mie:d=1um,m=1.2"``, ``"table:FILE"`` or a model object.
    photons : int
        Photons per distinct medium (channels with identical optics are traced once).
    seed : int
        Same seed, same numbers.
    beam_radius_mm : float
        0 for a pencil beam, else a top-hat disc of that radius.
    r_max_mm, bins : radial tally on the screen (default r_max 2·L).
    backend : {"opencl", "numpy"}
        The OpenCL kernel, or the float64 NumPy reference tracer (slow).

    Returns
    -------
    SimulationOutput
        ``out.channel("G").radial`` is the irradiance on the screen per order (0, 1, ≥ 2), mm⁻² per
        unit beam power, per annulus ``out.channel("G").r_edges_mm``.

    Examples
    --------
    >>> import phasecat
    >>> out = phasecat.simulate(depth_mm=0.2, sigma_t=10, sigma_s=9, phase="hg:0.75", channels=["G"],
    ...                         photons=20000, seed=1)
    >>> t = out.channel("G").total_transmittance
    >>> 0.6 < t.value < 0.7
    True
    """
    from .photon import Beam, Medium, SlabScene
    from .photon import simulate as _simulate

    st, ss = _per_channel("sigma_t", sigma_t, channels), _per_channel("sigma_s", sigma_s, channels)
    media = tuple(Medium(c, st[c], ss[c], phase) for c in channels)
    beam = Beam(profile="tophat", radius_mm=beam_radius_mm) if beam_radius_mm > 0 else Beam(profile="pencil")
    scene = SlabScene(depth_mm=depth_mm, media=media, beam=beam, r_max_mm=r_max_mm, bins=bins)
    return _simulate(scene, photons=photons, seed=seed, engine="mc", backend=backend)  # type: ignore[arg-type]


def synth_frame(*, orders: str = "auto", **kwargs: Any) -> SynthFrameSet:
    """A synthetic rig capture (exposure bracket of CFA mosaics) with its truth.

    Keyword arguments are those of :func:`phasecat.pipelines.synth.synthesize_campaign_frame`:
    ``phase`` (spec or model), ``depth_mm``, ``sigma_t`` and ``sigma_s`` (mm⁻¹), ``pixel_pitch_mm``,
    ``size`` (width, height in pixels), ``exposures_s``, ``seed`` …  ``orders`` is "auto" here, as
    on the command line: the halo holds every scattering order (photon-traced) unless multiple
    scattering is below 1 % of single scattering; "single" gives the single-scattering image only.

    Returns
    -------
    SynthFrameSet
        ``frames`` (uint16 mosaics), ``exposure_times_s``, ``truth`` (the phase function tables).

    Examples
    --------
    >>> import phasecat
    >>> capture = phasecat.synth_frame(phase="hg:0.9", depth_mm=50, sigma_t=0.01, sigma_s=0.009,
    ...                                size=(120, 80), exposures_s=[0.02])
    >>> capture.frames[0].shape, str(capture.frames[0].dtype)
    ((80, 120), 'uint16')
    """
    from .synth import synthesize_campaign_frame

    return synthesize_campaign_frame(orders=orders, **kwargs)  # type: ignore[arg-type]
