"""A medium's extinction σt and scattering σs per channel, measured on the rig against a clear reference.

The unscattered beam crosses the liquid depth L and keeps the fraction exp(−σt·L) of its power
(Beer–Lambert).  The same rig photographs the sample and a reference cell of clear water (or the empty
cell) with the same camera settings and beam power; the ratio of the two spot powers, each with the
single-scattering halo under it removed, gives

    σt = −ln(P_sample / P_reference) / L,

with its σ from the shot and read noise of the summed spot samples.  σs then follows from the scattered
flux: the estimate's scale ∫x dω (the scattered irradiance integrated over the sphere) equals
k·P_reference·σs, so σs = ∫x dω / P_reference and the albedo is σs/σt.  Both are what the extraction
computes when it is given a reference frame (``extract_frame_set(..., reference=...)``); this module runs
it for that purpose alone (no multiple-scattering correction) and reports the coefficients, their σ,
the optical depth σt·L and the albedo.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from phasecat.schemas import CHANNELS, ExtractionOptions, RigCalibration

__all__ = ["ChannelCoefficientMeasurement", "CoefficientMeasurement", "measure_coefficients"]

#: Above this single-scattering optical depth σs·L the halo holds a noticeable share of multiple
#: scattering that the single-scattering estimate does not remove (σs comes out too large).
MS_WARN_TAU_S = 0.1


@dataclass(frozen=True)
class ChannelCoefficientMeasurement:
    """One channel: σt, σs in mm⁻¹ with their 1σ, the albedo σs/σt and the optical depth σt·L."""

    channel: str
    sigma_t: float
    sigma_t_std: float
    sigma_s: float
    sigma_s_std: float
    albedo: float
    albedo_std: float
    optical_depth: float

    def as_dict(self) -> dict[str, Any]:
        return dict(vars(self))


@dataclass(frozen=True)
class CoefficientMeasurement:
    """Every channel's coefficients, the depth they rest on, and what the user must know about them."""

    depth_mm: float
    channels: tuple[ChannelCoefficientMeasurement, ...]
    warnings: tuple[str, ...] = ()
    timings_s: dict[str, float] = field(default_factory=dict)

    def option(self, name: str) -> str:
        """``sigma_t`` or ``sigma_s`` as the comma list (R,G,B order) that ``--sigma-t``/``--sigma-s`` take."""
        by = {c.channel: getattr(c, name) for c in self.channels}
        return ",".join(f"{by[c]:.5g}" for c in CHANNELS if c in by)

    def as_dict(self) -> dict[str, Any]:
        return {"depth_mm": self.depth_mm, "channels": [c.as_dict() for c in self.channels],
                "sigma_t": self.option("sigma_t"), "sigma_s": self.option("sigma_s"),
                "warnings": list(self.warnings), "timings_s": dict(self.timings_s)}


def measure_coefficients(
    frames: Sequence[Any],
    *,
    reference: Sequence[Any],
    calibration: RigCalibration,
    channels: Sequence[str] = CHANNELS,
    dark: Any | None = None,
    flat: Any | None = None,
) -> CoefficientMeasurement:
    """σt and σs per channel from a sample capture and a clear reference capture of the same rig.

    Args:
        frames: the sample's frames (one capture: a bracket when several; RAW paths, bytes or frames).
        reference: the clear-water (or empty-cell) frames, same camera settings and beam power; the
            beam spot must be unsaturated in at least one of them, as in the sample's.
        calibration: the rig (depth L, pitch or mapping, beam radius).
        channels: the channels to measure.
        dark, flat: optional dark frame and flat field.

    Raises:
        ValueError: in one line, for bad input, or a channel whose spot powers cannot be compared
            (saturated in every frame, or the sample brighter than the reference).
    """
    frames, reference, chans = list(frames), list(reference), [str(c).upper() for c in channels]
    if not frames:
        raise ValueError("no sample frames given")
    if not reference:
        raise ValueError("no reference frames given (a capture of clear water or the empty cell)")
    bad = [c for c in chans if c not in CHANNELS]
    if bad or not chans or len(set(chans)) != len(chans):
        raise ValueError(f"channels must be distinct names among R, G, B, got {list(channels)!r}")
    depth = float(calibration.depth_mm)
    if not (math.isfinite(depth) and depth > 0):
        raise ValueError(f"calibration.depth_mm must be a positive number of millimetres, got {depth!r}")
    # lazy: the extraction pulls in SciPy and the kernels; a module importing this one need not
    from phasecat.pipelines.extract.core import extract_frame_set

    t0 = time.perf_counter()
    result = extract_frame_set(frames, calibration=calibration, reference=reference, dark=dark, flat=flat,
                               options=ExtractionOptions(channels=chans, ms_correction="off"))
    out, missing, warnings = [], [], []
    for d in result.diagnostics:
        ch, c = d.channel.value, d.coefficients_estimated
        if c is None:
            missing.append(ch)
            continue
        st, ss = float(c.sigma_t), float(c.sigma_s)
        st_std, ss_std = float(c.sigma_t_std or 0.0), float(c.sigma_s_std or 0.0)
        albedo = ss / st if st > 0 else float("nan")
        a_std = albedo * math.hypot(ss_std / ss if ss > 0 else 0.0, st_std / st) if st > 0 else float("nan")
        out.append(ChannelCoefficientMeasurement(
            channel=ch, sigma_t=st, sigma_t_std=st_std, sigma_s=ss, sigma_s_std=ss_std, albedo=albedo,
            albedo_std=a_std, optical_depth=st * depth))
        if ss * depth > MS_WARN_TAU_S:
            warnings.append(f"channel {ch}: σs·L = {ss * depth:.3g} > {MS_WARN_TAU_S:g}: multiple scattering "
                            "in the halo may make σs come out high; dilute the sample for this measurement")
        if st > 0 and st_std > 0.2 * st:
            warnings.append(f"channel {ch}: σt is uncertain by {100 * st_std / st:.0f} %: the sample attenuates "
                            "the beam too little at this depth (a deeper cell or a denser sample helps)")
    if missing:
        raise ValueError(
            f"channel {', '.join(missing)}: the spot powers of sample and reference cannot be compared (the "
            "beam spot is saturated in every frame of one capture, or the sample passes more light than the "
            "reference); add a shorter exposure to both brackets and keep the beam power the same")
    return CoefficientMeasurement(depth_mm=depth, channels=tuple(out), warnings=tuple(warnings),
                                  timings_s={"total": time.perf_counter() - t0})
