"""Preview images of a medium rendered with its measured phase functions (Mitsuba 3, volumetric path tracing).

:func:`render_preview` puts a homogeneous medium — per channel σt, σs (mm⁻¹) and p(θ) — into one of
three small scenes (a tank, a sphere, a glass; scene units are millimetres, so the coefficients go in
unchanged), renders each distinct channel with its phase function tabulated for Mitsuba, to a sample
count or a noise target, denoises the result and returns it with its PNG files.

The modules, in the order a preview needs them:

* :mod:`.variant` — Mitsuba, imported and its variant (LLVM or scalar) chosen on first use;
* :mod:`.tabphase` — a phase function as Mitsuba's ``tabphase`` table (grid refinement, delta-M cut);
* :mod:`.media` — the ``media`` argument: channels, which of them share a render, Mitsuba media;
* :mod:`.concentration` — the dilution factor from the measurement conditions;
* :mod:`.scenes` — the three scenes (camera, lights, floor, glass mesh) as Mitsuba scene dicts;
* :mod:`.passes` — samples in passes: running sums, noise estimate, adaptive stopping;
* :mod:`.denoise` — Intel Open Image Denoise and its albedo/normal guides;
* :mod:`.depth` — the path depth from an energy budget (``max_depth="auto"``);
* :mod:`.images` — linear radiance to sRGB PNG;
* :mod:`.preview` — :func:`render_preview` and :func:`render_backdrop`, which drive the others;
* :mod:`.compare` — the measured phase functions beside a Henyey–Greenstein of the same g;
* :mod:`.export` — a medium for other renderers: Mitsuba 3 scene (XML, dict), JSON, CSV.

Every name of the modules' public interface is importable from this package.
"""

from __future__ import annotations

from .compare import Comparison, hg_media, render_hg_comparison, side_by_side

# ``name as name``: importable from here but left out of ``__all__`` — the constants, renderer_name, and
# the private helpers other packages use (the Mitsuba handle _mi, _tabphase_string, _Mesh).
from .concentration import DILUTION_KEYS as DILUTION_KEYS
from .concentration import FRACTION_KEYS as FRACTION_KEYS
from .concentration import concentration_from_conditions, parse_dilution
from .denoise import AOV_SAMPLES, denoise_image, denoiser_available, guide_buffers
from .depth import DepthBudget, depth_budget
from .images import encode_png, tonemap_srgb
from .media import CHANNELS, PhaseGroup
from .passes import MIN_ADAPTIVE_PASSES as MIN_ADAPTIVE_PASSES
from .preview import AUTO_MAX_DEPTH as AUTO_MAX_DEPTH
from .preview import RenderOutput, render_backdrop, render_preview
from .scenes import GLASS_IOR as GLASS_IOR
from .scenes import SCENE_RADIUS_MM as SCENE_RADIUS_MM
from .scenes import SCENES
from .scenes import _Mesh as _Mesh
from .tabphase import TAB_N_MAX as TAB_N_MAX
from .tabphase import TAB_N_MIN as TAB_N_MIN
from .tabphase import FloatArray as FloatArray
from .tabphase import Tabulation, tabulate_phase
from .tabphase import _tabphase_string as _tabphase_string
from .variant import LLVM_MIN_MAJOR as LLVM_MIN_MAJOR
from .variant import RENDERER_VERSION, find_libllvm, mitsuba_variant, requested_variant, variant_notes
from .variant import _mi as _mi
from .variant import renderer_name as renderer_name

__all__ = [
    "CHANNELS",
    "Comparison",
    "DepthBudget",
    "depth_budget",
    "hg_media",
    "render_hg_comparison",
    "side_by_side",
    "RENDERER_VERSION",
    "SCENES",
    "PhaseGroup",
    "RenderOutput",
    "Tabulation",
    "AOV_SAMPLES",
    "concentration_from_conditions",
    "denoise_image",
    "denoiser_available",
    "encode_png",
    "find_libllvm",
    "guide_buffers",
    "mitsuba_variant",
    "parse_dilution",
    "requested_variant",
    "variant_notes",
    "render_backdrop",
    "render_preview",
    "tabulate_phase",
    "tonemap_srgb",
]
