"""Synthetic camera frames of the screen: ideal irradiance → Bayer sensor → DNG.

The scene (docs/physics.md §2): a beam crosses the liquid along +z and hits the
diffusing screen at the beam centre; the camera under the screen sees the
radial halo E(r) of the scattered light (one profile per colour channel) plus
the unscattered spot, power P0·e^{−σt L}, spread over a disc or a Gaussian of
the beam radius.  This package turns that into what a real camera records:

1. :func:`render_screen` — the ideal irradiance averaged over every CFA pixel
   (each sample sees its own channel's profile).  The profile is steep near
   r = 0 (E1 ∝ 1/r for a pencil beam), so pixels near the centre are
   supersampled (32×32 close to the beam, 8×8 out to 32 px, midpoint beyond,
   where the midpoint error is < 1e-4 relative).
2. :func:`expose` — gain (DN per unit irradiance·s), exposure time, Poisson shot
   noise on photo-electrons, Gaussian read noise, dark current, black level,
   rounding and clipping at the white level (14 bit: 16383).
3. :func:`expose_bracket` / :func:`dark_frame` — an exposure bracket of the same
   scene with independent noise, and dark frames.
4. :func:`synthesize_campaign_frame` — the whole thing from a phase function
   and the medium's coefficients, with a truth dictionary (phase tables per
   channel, coefficients, geometry, calibration, sensor and noise parameters);
   :func:`write_frame_set` writes the DNGs and the JSON sidecar.

Through a real-looking camera (lens distortion, tilt, vignetting):
:func:`render_screen_camera`, and the calibration targets
:func:`synthesize_chessboard_frame` and :func:`synthesize_flat_frame`.

Units: irradiance in beam-power units per mm² (the forward model's E1 with
``power`` = P0), lengths in mm, exposure in s, sensor values in DN.  Pixel
centres sit at integer coordinates (x = column, y = row).  A fixed seed gives
identical frames; every frame draws from its own stream
(``SeedSequence(seed, spawn_key=(role, index))``), so adding exposures to a
bracket leaves the earlier frames unchanged.

The modules, in the order a frame is made:

- :mod:`.profiles` — :class:`RadialProfile`, a halo E(r) tabulated for fast, power-conserving evaluation;
- :mod:`.halo` — the halo of a liquid: phase models per channel, E1(r) of the forward model, multiple
  scattering from the photon tracer, the screen's response T(θ);
- :mod:`.irradiance` — the ideal irradiance per CFA sample, on a pixel grid or through a camera;
- :mod:`.sensor` — :class:`SensorModel` and the noisy exposures;
- :mod:`.campaign` — :func:`synthesize_campaign_frame`, the whole capture with its truth;
- :mod:`.calibration_frames` — chessboard and flat-field frames through a camera;
- :mod:`.frame_set` — :class:`SynthFrameSet` and :func:`write_frame_set` (DNG files and JSON sidecar).
"""

from __future__ import annotations

from ..rawio import CHANNELS as CHANNELS
from ..rawio import WHITE_LEVEL_14BIT as WHITE_LEVEL_14BIT
from ..rawio import cfa_channel_map as cfa_channel_map
from ..rawio import parse_cfa_pattern as parse_cfa_pattern
from ..rawio import write_dng
from .calibration_frames import render_chessboard as render_chessboard
from .calibration_frames import synthesize_chessboard_frame as synthesize_chessboard_frame
from .calibration_frames import synthesize_flat_frame as synthesize_flat_frame
from .campaign import synthesize_campaign_frame
from .frame_set import SynthFrameSet, WrittenFrameSet, write_frame_set
from .irradiance import BeamProfile as BeamProfile
from .irradiance import render_screen
from .irradiance import render_screen_camera as render_screen_camera
from .profiles import ProfileLike, RadialProfile
from .progress import SynthStep as SynthStep
from .sensor import SensorModel, dark_frame, expose, expose_bracket

__all__ = [
    "ProfileLike",
    "RadialProfile",
    "SensorModel",
    "SynthFrameSet",
    "WrittenFrameSet",
    "dark_frame",
    "expose",
    "expose_bracket",
    "render_screen",
    "synthesize_campaign_frame",
    "write_dng",
    "write_frame_set",
]
