"""Frames in, one linear HDR estimate out: decode once, validate, crop, dark/flat, bracket merge.

Everything stays on the CFA mosaic (docs/physics.md §4): a :class:`Mosaic` holds
float32 values in DN per second of exposure, with the channel index of every
sample (RAW) or one plane per channel (linear images).  Saturated samples
(saturated in every exposure of the bracket) are masked, never clipped.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from phasecat.pipelines.rawio import CHANNEL_INDEX, CHANNELS, LinearFrame, RawFrame, load_frame

FrameInput = str | os.PathLike[str] | bytes | bytearray | np.ndarray | RawFrame | LinearFrame

#: Fraction of saturated samples above which a frame is refused as all-saturated.
ALL_SATURATED_FRACTION = 0.9
#: A sample above black + this many noise σ is signal (for the all-dark test).
SIGNAL_SIGMA = 8.0
#: Fewest signal samples a frame needs (isolated hot pixels are not a signal).
MIN_SIGNAL_SAMPLES = 8
#: In a bracket, samples above this fraction of full scale are left to the shorter exposures.
HDR_USABLE = 0.9


def frame_name(frame: object) -> str:
    if isinstance(frame, (RawFrame, LinearFrame)):
        return frame.source
    if isinstance(frame, (str, os.PathLike)):
        return os.fspath(frame)
    if isinstance(frame, (bytes, bytearray)):
        return "<bytes>"
    return "<array>"


def decode(
    frames: Sequence[FrameInput],
    *,
    channels: Sequence[str],
    exposure_times_s: Sequence[float] | None = None,
    role: str = "frame",
    progress: bool = False,
) -> list[RawFrame | LinearFrame]:
    """Decode every input once (LibRaw / OpenImageIO / arrays) and check that they form one bracket.

    Raises:
        ValueError: naming the file, for corrupt input, mismatched sizes or kinds, missing or
            invalid exposure times in a bracket, NaN pixels.
    """
    if len(frames) == 0:
        raise ValueError(f"no {role}s given")
    if exposure_times_s is not None and len(exposure_times_s) != len(frames):
        raise ValueError(
            f"exposure_times_s has {len(exposure_times_s)} values for {len(frames)} {role}s"
        )
    iterator: Any = frames
    if progress and len(frames) > 1:
        from tqdm import tqdm

        iterator = tqdm(frames, desc=f"decode {role}s", unit="frame")
    out: list[RawFrame | LinearFrame] = []
    for i, f in enumerate(iterator):
        t = None if exposure_times_s is None else float(exposure_times_s[i])
        if t is not None and not (math.isfinite(t) and t > 0):
            raise ValueError(f"exposure_times_s[{i}] must be positive, got {t!r}")
        if isinstance(f, (str, os.PathLike)) and not Path(f).is_file():
            raise FileNotFoundError(f"{role} file not found: {os.fspath(f)!r}")
        fr = load_frame(f, channels=list(channels), exposure_time_s=t)
        if t is not None and fr.exposure_time_s != t:
            fr = _with_exposure(fr, t)
        out.append(fr)
    first = out[0]
    for fr in out[1:]:
        if type(fr) is not type(first):
            raise ValueError(f"{fr.source}: a bracket mixes RAW and linear images ({first.source} is the other kind)")
        if fr.shape != first.shape:
            raise ValueError(
                f"{fr.source}: frame size {fr.shape[1]}x{fr.shape[0]} does not match "
                f"{first.source} ({first.shape[1]}x{first.shape[0]}); a bracket must share one sensor size"
            )
    if len(out) > 1:
        for fr in out:
            if fr.exposure_time_s is None:
                raise ValueError(
                    f"{fr.source}: exposure time unknown; a bracket of {len(out)} frames needs one per frame "
                    "(in the file or exposure_times_s)"
                )
    for fr in out:
        if isinstance(fr, RawFrame) and isinstance(fr.cfa, np.ndarray) and fr.cfa.dtype.kind == "f":
            if not np.isfinite(fr.cfa).all():
                raise ValueError(f"{fr.source}: mosaic has NaN or infinite values")
    return out


def _with_exposure(fr: RawFrame | LinearFrame, t: float) -> RawFrame | LinearFrame:
    import dataclasses

    return dataclasses.replace(fr, exposure_time_s=t)


@dataclass
class Mosaic:
    """Linear samples of the cropped region of interest.

    values: float32, (h, w) for a CFA mosaic or (P, h, w) for planes; DN per second.
    channel_map: int8 (h, w) channel of every CFA sample, or None for planes.
    plane_channels: channel index of each plane (planes only).
    valid: bool, same shape as values: usable samples (not saturated in every exposure, finite).
    saturated: bool, same shape: saturated in every exposure.
    x0, y0: pixel offset of the crop in the full frame.
    noise_var: float32 like values or None: modelled variance per sample (DN/s)², for the spot power.
    unsaturated_short: True when the bracket's shortest exposure has no saturated sample in the crop core.
    """

    values: np.ndarray
    channel_map: np.ndarray | None
    plane_channels: tuple[int, ...]
    valid: np.ndarray
    saturated: np.ndarray
    x0: int
    y0: int
    exposure_s: tuple[float, ...]
    white_dn_per_s: float
    time_sum: np.ndarray | float = 1.0  # Σ exposure (s) of the exposures each sample came from
    n_used: np.ndarray | int = 1  # how many exposures each sample came from

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.values.shape[-2]), int(self.values.shape[-1]))


def preview(frame: RawFrame | LinearFrame, factor: int) -> np.ndarray:
    """Block-summed float32 image (all channels together; a 2×2 CFA block holds one of each colour).

    ``factor`` is even for a CFA mosaic so every block has the same colour mix.
    """
    if isinstance(frame, RawFrame):
        data = frame.cfa
        black = float(np.mean(frame.raw_black)) if frame.raw_black else 0.0
        h, w = data.shape
        hh, ww = (h // factor) * factor, (w // factor) * factor
        if hh == 0 or ww == 0:
            raise ValueError(f"{frame.source}: frame {w}x{h} is too small")
        # one 2×2 CFA block per cell (all four colours): a strided look, not a full pass over 24 MP
        out = np.zeros((hh // factor, ww // factor), np.float32)
        for dy in (0, 1):
            for dx in (0, 1):
                out += data[dy:hh:factor, dx:ww:factor][: hh // factor, : ww // factor]
        return out * np.float32(factor * factor / 4.0) - np.float32(black * factor * factor)
    data = frame.planes.sum(axis=2)
    h, w = data.shape
    hh, ww = (h // factor) * factor, (w // factor) * factor
    if hh == 0 or ww == 0:
        raise ValueError(f"{frame.source}: frame {w}x{h} is too small")
    block = data[:hh, :ww].reshape(hh // factor, factor, ww // factor, factor)
    return block.sum(axis=(1, 3), dtype=np.float64).astype(np.float32)


def check_signal(frames: Sequence[RawFrame | LinearFrame], *, margin: float) -> None:
    """Refuse all-dark and all-saturated frames (ValueError naming the file).

    A frame is dark only when *nothing* in it stands above the noise: the short member of a bracket
    may record the unscattered spot alone (a few dozen samples in millions), and that is its purpose.
    The test counts the samples of the full frame above black + :data:`SIGNAL_SIGMA` × noise (read
    noise estimated from the darker half of a strided look); :data:`MIN_SIGNAL_SAMPLES` of them make
    a signal (Gaussian noise crosses 8σ about once in 10¹⁵ samples; a couple of hot pixels do not count).
    """
    for fr in frames:
        if isinstance(fr, RawFrame):
            # strided look for the saturation fraction and the noise: cheap on 24 MP, ~1.5 M samples
            step = max(1, int(math.sqrt(fr.cfa.size / 1.5e6)))
            sub = fr.cfa[::step, ::step]
            sat = float(np.mean(sub >= fr.white_level - margin))
            black = float(np.max(fr.raw_black)) if fr.raw_black else 0.0
            low = sub[sub <= np.percentile(sub, 50)]
            noise = float(np.std(low)) + 1.0  # +1 DN: quantisation
            full = fr.cfa
            base = black
        else:
            sub = fr.planes[:: max(1, fr.shape[0] // 1000), :: max(1, fr.shape[1] // 1000)]
            sat = float(np.mean(fr.saturated(margin)[:: max(1, fr.shape[0] // 1000)])) if fr.white_level else 0.0
            low = sub[sub <= np.percentile(sub, 50)]
            noise = float(np.std(low)) + 1e-12
            full = fr.planes
            base = 0.0  # linear frames are black-subtracted
        if sat >= ALL_SATURATED_FRACTION:
            raise ValueError(f"{fr.source}: {100 * sat:.0f} % of samples are saturated: frame is all-saturated")
        thr = base + SIGNAL_SIGMA * noise
        n_above = int(np.count_nonzero(full > thr))
        if n_above < MIN_SIGNAL_SAMPLES:
            top = float(np.max(full)) - base
            raise ValueError(
                f"{fr.source}: frame is all dark ({n_above} samples above the noise: brightest "
                f"{top:.3g} above black, noise {noise:.3g}; need {MIN_SIGNAL_SAMPLES} samples above "
                f"{SIGNAL_SIGMA:g}× the noise)"
            )


def _crop_raw(fr: RawFrame, box: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    y0, y1, x0, x1 = box
    cfa = fr.cfa[y0:y1, x0:x1]
    lut = np.zeros(max(int(fr.raw_colors.max()) + 1, len(fr.raw_black)), np.float32)
    lut[: len(fr.raw_black)] = fr.raw_black
    black = lut[fr.raw_colors[y0:y1, x0:x1]]
    return cfa, black, fr.channel_map[y0:y1, x0:x1]


def merge(
    frames: Sequence[RawFrame | LinearFrame],
    box: tuple[int, int, int, int],
    *,
    channels: Sequence[str],
    margin: float = 0.0,
    dark: RawFrame | LinearFrame | None = None,
    flat: RawFrame | LinearFrame | None = None,
    read_noise_dn: float | None = None,
    gain_e_per_dn: float | None = None,
) -> Mosaic:
    """Crop every frame to ``box`` (y0, y1, x0, x1), subtract dark (or black), divide by the flat,
    and merge the bracket into DN per second.

    The merge is the maximum-likelihood combination of the unsaturated exposures: weights
    t_k² / (σ_read² + x̂·t_k/gain), which reduces to Σ DN / Σ t when read noise is negligible
    or unknown.
    """
    _check_companions(frames[0], dark, flat)
    times = [fr.exposure_time_s or 1.0 for fr in frames]
    if isinstance(frames[0], RawFrame):
        raw = _RawBracket(frames, box, times, margin, dark)
        flat_gain = None
        if flat is not None:
            assert isinstance(flat, RawFrame)
            fc, fb, fch = _crop_raw(flat, box)
            flat_gain = _normalise_flat(fc.astype(np.float32) - fb, fch, flat.source)
        if len(frames) == 1 and flat_gain is None:
            return raw.single()
        return raw.merged(flat_gain, read_noise_dn, gain_e_per_dn)
    return _merge_planes(frames, box, channels, times, margin, dark, flat)


def _check_companions(
    first: RawFrame | LinearFrame, dark: RawFrame | LinearFrame | None, flat: RawFrame | LinearFrame | None
) -> None:
    """A dark frame and a flat field must be images of the frames' size and kind."""
    for extra, role in ((dark, "dark frame"), (flat, "flat field")):
        if extra is not None and extra.shape != first.shape:
            raise ValueError(
                f"{extra.source}: {role} size {extra.shape[1]}x{extra.shape[0]} does not match the frames "
                f"({first.shape[1]}x{first.shape[0]})"
            )
        if extra is not None and type(extra) is not type(first):
            raise ValueError(f"{extra.source}: {role} is not the same kind of image as the frames")


class _RawBracket:
    """A bracket of RAW frames cropped to one box: per-exposure values and the merge into DN/s."""

    def __init__(self, frames: Sequence[RawFrame | LinearFrame], box: tuple[int, int, int, int],
                 times: list[float], margin: float, dark: RawFrame | LinearFrame | None) -> None:
        y0, y1, x0, x1 = box
        self.frames, self.box, self.times, self.margin = frames, box, times, margin
        self.order = np.argsort(times)
        first = frames[0]
        assert isinstance(first, RawFrame)
        self.channel_map = first.channel_map[y0:y1, x0:x1]
        self.dark_dn = None
        if dark is not None:
            assert isinstance(dark, RawFrame)
            self.dark_dn = dark.cfa[y0:y1, x0:x1].astype(np.float32)
        self.white = min(float(fr.white_level or 0.0) for fr in frames)

    def values(self, k: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Exposure k: dark- (or black-) subtracted DN, the usable-sample mask, the exposure time (s)."""
        fr = self.frames[k]
        assert isinstance(fr, RawFrame)
        cfa, black, _ = _crop_raw(fr, self.box)
        limit = fr.white_level - self.margin
        if len(self.frames) > 1 and k != int(self.order[0]):
            # near full scale the noise is clipped (a biased mean); a shorter exposure has those samples
            b0 = float(np.mean(fr.raw_black))
            limit = min(limit, b0 + HDR_USABLE * (fr.white_level - b0))
        v = cfa.astype(np.float32) - (self.dark_dn if self.dark_dn is not None else black)
        return v, cfa < limit, float(self.times[k])

    def single(self) -> Mosaic:
        """One exposure: no merge, just black (or dark) subtraction per sample, in float32."""
        y0, y1, x0, x1 = self.box
        fr = self.frames[0]
        assert isinstance(fr, RawFrame)
        cfa = fr.cfa[y0:y1, x0:x1]
        v = cfa.astype(np.float32)
        if self.dark_dn is not None:
            v -= self.dark_dn
        else:
            _subtract_black(v, fr, y0, x0)
        t = float(self.times[0])
        if t != 1.0:
            v *= np.float32(1.0 / t)
        valid = cfa < np.uint16(max(min(fr.white_level - self.margin, 65535), 0))
        saturated = ~valid
        v[saturated] = 0.0
        return Mosaic(v, self.channel_map, (), valid, saturated, x0, y0, tuple(self.times), self.white / t, t, 1)

    def _sum_dn(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | int]:
        """Pass 1: Σ DN and Σ t over the unsaturated exposures (optimal when shot noise dominates)."""
        num: np.ndarray | None = None
        den: np.ndarray | None = None
        n_used: np.ndarray | int = 0
        for k in self.order:
            v, ok, t = self.values(int(k))
            vk = np.where(ok, v, np.float32(0.0))
            tk = np.where(ok, np.float32(t), np.float32(0.0))
            num = vk if num is None else num + vk
            den = tk if den is None else den + tk
            n_used = n_used + ok.astype(np.uint8)
        assert num is not None and den is not None
        return num, den, n_used

    def _weighted(self, pilot: np.ndarray, read_noise_dn: float, gain_e_per_dn: float
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Pass 2: Σ w·DN/t and Σ w with w = t²/(σ_read² + x̂·t/gain) from the pass-1 estimate x̂ (not
        from each frame's own value, which would correlate weight and value and bias the mean)."""
        num: np.ndarray | None = None
        den: np.ndarray | None = None
        for k in self.order:
            v, ok, t = self.values(int(k))
            wk = np.where(ok, (t * t) / (read_noise_dn**2 + pilot * (t / gain_e_per_dn)), 0.0).astype(np.float32)
            num = wk * (v / np.float32(t)) if num is None else num + wk * (v / np.float32(t))
            den = wk if den is None else den + wk
        assert num is not None and den is not None
        return num, den

    def merged(self, flat_gain: np.ndarray | None, read_noise_dn: float | None,
               gain_e_per_dn: float | None) -> Mosaic:
        """The bracket merged into DN/s (the two passes), divided by the flat's relative gain."""
        y0, _, x0, _ = self.box
        num, den, n_used = self._sum_dn()
        time_sum: np.ndarray = den
        if len(self.frames) > 1 and read_noise_dn and gain_e_per_dn:
            pilot = np.maximum(np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0), 0.0).astype(np.float32)
            num, den = self._weighted(pilot, read_noise_dn, gain_e_per_dn)
        valid = den > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            values = np.where(valid, num / np.where(valid, den, 1.0), np.float32(0.0)).astype(np.float32)
        if flat_gain is not None:
            good = flat_gain > 0
            values = np.where(good, values / np.where(good, flat_gain, 1.0), 0.0).astype(np.float32)
            valid &= good
        saturated = den <= 0  # saturated in every exposure
        if not np.isfinite(values).all():
            raise ValueError(f"{self.frames[0].source}: NaN or infinite values after the bracket merge")
        white_rate = self.white / float(max(self.times))
        return Mosaic(values, self.channel_map, (), valid, saturated, x0, y0, tuple(self.times), white_rate,
                      time_sum, n_used)


def _merge_planes(
    frames: Sequence[RawFrame | LinearFrame], box: tuple[int, int, int, int], channels: Sequence[str],
    times: list[float], margin: float, dark: RawFrame | LinearFrame | None, flat: RawFrame | LinearFrame | None,
) -> Mosaic:
    """Linear images: one plane per requested channel, Σ value / Σ t over the unsaturated exposures."""
    y0, y1, x0, x1 = box
    idx = tuple(CHANNEL_INDEX[c] for c in channels)
    num_p = None
    den_p = None
    for k in np.argsort(times):
        lf = frames[int(k)]
        assert isinstance(lf, LinearFrame)
        planes = np.stack([lf.linear(c)[y0:y1, x0:x1] for c in channels])
        if not np.isfinite(planes).all():
            raise ValueError(f"{lf.source}: NaN or infinite pixel values")
        ok = np.ones(planes.shape, bool) if lf.white_level is None else planes < (lf.white_level - margin)
        if dark is not None:
            assert isinstance(dark, LinearFrame)
            planes = planes - np.stack([dark.linear(c)[y0:y1, x0:x1] for c in channels])
        t = float(times[int(k)])
        vk = np.where(ok, planes, 0.0).astype(np.float32)
        tk = np.where(ok, np.float32(t), np.float32(0.0))
        num_p = vk if num_p is None else num_p + vk
        den_p = tk if den_p is None else den_p + tk
    assert num_p is not None and den_p is not None
    valid = den_p > 0
    values = np.where(valid, num_p / np.where(valid, den_p, 1.0), 0.0).astype(np.float32)
    saturated = ~valid
    if flat is not None:
        assert isinstance(flat, LinearFrame)
        fp = _plane_gains(flat, box, channels)
        good = fp > 0
        values = np.where(good, values / np.where(good, fp, 1.0), 0.0).astype(np.float32)
        valid &= good
    wl = min((fr.white_level for fr in frames if isinstance(fr, LinearFrame) and fr.white_level), default=None)
    white_rate = float(wl) / float(max(times)) if wl else math.inf
    return Mosaic(values, None, idx, valid, saturated, x0, y0, tuple(times), white_rate)


def _plane_gains(flat: LinearFrame, box: tuple[int, int, int, int], channels: Sequence[str]) -> np.ndarray:
    """A linear flat field → relative gain per plane, median 1 over the crop's positive values."""
    y0, y1, x0, x1 = box
    fp = np.stack([flat.linear(c)[y0:y1, x0:x1] for c in channels]).astype(np.float32)
    for i in range(fp.shape[0]):
        m = float(np.median(fp[i][fp[i] > 0])) if np.any(fp[i] > 0) else 0.0
        if not m > 0:
            raise ValueError(f"{flat.source}: flat field has no positive values in channel {channels[i]}")
        fp[i] /= m
    return fp


def _subtract_black(v: np.ndarray, fr: RawFrame, y0: int, x0: int) -> None:
    """In place: subtract the per-colour black level; a 2×2-periodic CFA needs four strided
    subtractions instead of a per-sample gather."""
    rc = fr.raw_colors
    periodic = rc.shape[0] >= 4 and rc.shape[1] >= 4 and all(
        np.array_equal(rc[dy::2, dx::2][: rc.shape[0] // 2 - 1, : rc.shape[1] // 2 - 1],
                       np.full((rc.shape[0] // 2 - 1, rc.shape[1] // 2 - 1), rc[dy, dx]))
        for dy in (0, 1) for dx in (0, 1)
    ) if rc.size <= 4_000_000 else _periodic_probe(rc)
    if periodic:
        for dy in (0, 1):
            for dx in (0, 1):
                c = int(rc[(y0 + dy) % 2, (x0 + dx) % 2])
                v[dy::2, dx::2] -= np.float32(fr.raw_black[c] if c < len(fr.raw_black) else 0.0)
        return
    lut = np.zeros(max(int(rc.max()) + 1, len(fr.raw_black)), np.float32)
    lut[: len(fr.raw_black)] = fr.raw_black
    v -= lut[rc[y0 : y0 + v.shape[0], x0 : x0 + v.shape[1]]]


def _periodic_probe(rc: np.ndarray) -> bool:
    """2×2 periodicity of the colour index, checked on a strided sample (cheap on 24 MP)."""
    sub = rc[: (rc.shape[0] // 2) * 2, : (rc.shape[1] // 2) * 2]
    for dy in (0, 1):
        for dx in (0, 1):
            lat = sub[dy::2, dx::2][::7, ::7]
            if not np.all(lat == rc[dy, dx]):
                return False
    return True


def _normalise_flat(gain: np.ndarray, chmap: np.ndarray, source: str) -> np.ndarray:
    """Flat field → relative gain, mean 1 per channel over the crop."""
    out = gain.astype(np.float32, copy=True)
    for c in range(3):
        m = chmap == c
        if not np.any(m):
            continue
        vals = out[m]
        pos = vals[vals > 0]
        if pos.size == 0:
            raise ValueError(f"{source}: flat field has no positive values in channel {CHANNELS[c]}")
        out[m] = vals / np.float32(np.median(pos))
    return out
