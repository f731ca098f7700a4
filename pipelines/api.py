"""The public Python API: ``phasecat.extract``, ``phasecat.simulate``, ``phasecat.synth_frame``.

Thin keyword-only wrappers over :mod:`phasecat.pipelines` that take plain numbers (mm, mm⁻¹, seconds)
and return typed results with NumPy arrays.  Heavy modules are imported inside each function so that
``import phasecat`` stays cheap (it must not load NumPy, OpenCL, Celery, FastAPI or Mitsuba).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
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


class QualityFlagError(RuntimeError):
    """``extract(..., strict=True)``: the result carries error-severity quality flags (as ``phasecat extract
    --strict`` exits 3).  ``result`` is the full result (written to ``out`` all the same), ``flags`` the
    error flags."""

    def __init__(self, result: ExtractionResult, flags: Sequence[Any]) -> None:
        self.result = result
        self.flags = list(flags)
        codes = ", ".join(f.code + (f"[{f.channel.value}]" if f.channel else "") for f in self.flags)
        super().__init__(f"strict: {len(self.flags)} error-severity quality flag(s): {codes}; "
                         "see result.quality_flags, or call without strict=True to accept the result")


#: ExtractionOptions fields that have their own keyword (``options`` does not set them), as on the CLI
_OWN_KEYWORDS = ("method", "channels", "ms_correction", "n_theta")


def extract(
    frames: Sequence[Any],
    *,
    depth_mm: float | None = None,
    pixel_pitch_mm: float | None = None,
    calibration: Any = None,
    screen_radius_mm: float | None = None,
    beam_radius_mm: float | None = None,
    center: tuple[float, float] | None = None,
    sigma_t: float | Sequence[float] | Mapping[str, float] | None = None,
    sigma_s: float | Sequence[float] | Mapping[str, float] | None = None,
    reference: Any = None,
    method: str = "inverse",
    channels: Sequence[str] = _CHANNELS,
    ms_correction: str = "auto",
    n_theta: int = 181,
    options: Mapping[str, Any] | None = None,
    exposure_times_s: Sequence[float] | None = None,
    dark: Any = None,
    flat: Any = None,
    medium: str | None = None,
    conditions: Mapping[str, Any] | Any = None,
    strict: bool = False,
    truth: Any = None,
    out: str | Path | None = None,
    plot: str | Path | None = None,
    progress: bool = False,
) -> ExtractionResult:
    """Per-channel phase functions from one capture (one frame or an exposure bracket).

    The keywords are the options of ``phasecat extract`` (``--exposures`` is ``exposure_times_s``,
    ``--option KEY=VALUE`` is ``options={KEY: VALUE}``, ``--no-progress`` is ``progress=False``); only
    ``--json`` has none: the result is the return value.

    Parameters
    ----------
    frames : sequence
        RAW file paths, bytes, or CFA mosaics (``numpy`` uint16 arrays) of one capture.
    depth_mm : float, optional
        Liquid depth L above the screen, mm.  Required unless ``calibration`` gives it.
    pixel_pitch_mm : float, optional
        One pixel's size on the screen, mm.  Required unless ``calibration`` gives it; a calibrated
        mapping wins over it (an ``info`` flag says so).
    calibration : RigCalibration or path, optional
        A rig calibration (object, or a YAML/JSON file); the geometry keywords override it.
    screen_radius_mm, beam_radius_mm : float, optional
        Usable screen radius and the (top-hat) beam's radius, mm.
    center : (float, float), optional
        Beam centre (x, y) in pixels; found in the image when not given.
    sigma_t, sigma_s : float or per-channel values, optional
        Extinction and scattering coefficients, mm⁻¹.  Without them the phase functions are
        normalised on the sphere and the multiple-scattering correction cannot run.
    reference : optional
        A clear-water frame of the same rig: σt and σs are estimated from it.
    method : {"inverse", "exact", "paper"}
        Estimator (``paper`` is the published Eq. 8).
    channels : sequence of {"R", "G", "B"}; ms_correction : {"auto", "on", "off"}; n_theta : int (θ grid)
    options : mapping, optional
        Estimator tuning, the other fields of ``ExtractionOptions``: ``regularisation_rule``,
        ``normalisation``, ``ms_method``, ``ms_max_iterations``, ``ms_seed``, ``ms_photons``,
        ``ms_max_ratio``, ``ms_final_photons`` …  An unknown key is refused with the nearest valid one.
    exposure_times_s : sequence of float, optional
        Per frame, when arrays are given (RAW files carry their own).
    dark, flat : optional
        Dark frame and flat field of the same sensor.
    medium : str, optional
        Catalogue slug of the medium, kept in the result (for publishing).
    conditions : mapping or MeasurementConditions, optional
        Measurement conditions kept in the result, e.g. ``{"dilution": "1/100", "temperature_c": 20}``.
    strict : bool
        Raise :class:`QualityFlagError` when a quality flag has error severity (after writing ``out``
        and ``plot``); its ``result`` attribute holds the result.
    truth : optional
        The true phase function(s) of a synthetic capture, drawn dashed on ``plot``: a sidecar JSON
        written with the frames, a spec such as ``"hg:0.9"``, a model or a mapping channel → either.
    out, plot : path, optional
        Also write the result as JSON (atomically) / its figure as PNG.
    progress : bool (progress bars on stderr)

    Returns
    -------
    ExtractionResult
        ``result.channels[i]`` holds θ (radians), p (sr⁻¹, ∫p dω = 1), σ and the measured mask;
        ``result.table(channel)`` returns them as NumPy arrays, ``result.plot()`` draws them and
        ``result.to_csv()`` / ``result.to_dataframe()`` tabulate them.

    Raises
    ------
    ValueError
        A refused option, in one line naming it (``QualityFlagError``: see ``strict``).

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
    from ._extract_api import run_extraction

    result = run_extraction(
        list(frames), depth_mm=depth_mm, pixel_pitch_mm=pixel_pitch_mm, calibration=calibration,
        screen_radius_mm=screen_radius_mm, beam_radius_mm=beam_radius_mm, center=center,
        coefficients=_coefficients(sigma_t, sigma_s, channels), reference=reference,
        options=_options(options, method=method, channels=channels, ms_correction=ms_correction, n_theta=n_theta),
        exposure_times_s=exposure_times_s, dark=dark, flat=flat, medium=medium, conditions=conditions,
        truth=truth, out=out, plot=plot, progress=progress,
    )
    errors = [f for f in result.quality_flags if f.severity == "error"]
    if strict and errors:
        raise QualityFlagError(result, errors)
    return result


def _coefficients(sigma_t: Any, sigma_s: Any, channels: Sequence[str]) -> dict[str, Any] | None:
    from ..schemas import ChannelCoefficients

    if (sigma_t is None) != (sigma_s is None):
        raise ValueError("give both sigma_t and sigma_s, or neither")
    if sigma_t is None or sigma_s is None:
        return None
    st, ss = _per_channel("sigma_t", sigma_t, channels), _per_channel("sigma_s", sigma_s, channels)
    return {c: ChannelCoefficients(sigma_t=st[c], sigma_s=ss[c]) for c in channels}


def _options(options: Mapping[str, Any] | None, **own: Any) -> Any:
    """ExtractionOptions of the keywords and ``options``; a refused value is one line naming it."""
    from pydantic import ValidationError

    from ..schemas import ExtractionOptions
    from ..schemas.common import one_line

    given = dict(options or {})
    for key in _OWN_KEYWORDS:
        if key in given:
            raise ValueError(f"options[{key!r}]: pass it as the keyword {key}=")
    data = {**own, "channels": list(own["channels"]), **given}
    try:
        return ExtractionOptions.model_validate(data)
    except ValidationError as exc:
        raise ValueError(one_line(exc, prefix="options.")) from None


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
