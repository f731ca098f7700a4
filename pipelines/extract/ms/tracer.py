"""What both multiple-scattering methods ask of the rig: the photon tracer's scene and E_ms on the
profile's annuli, and the single-scattering kernel with the screen's response."""

from __future__ import annotations

from typing import Any

import numpy as np

from phasecat.schemas import ChannelCoefficients, RigCalibration

from ..estimators import kernel_for_bins


def single_scattering_kernel(sel: Any, nodes: np.ndarray, *, coef: ChannelCoefficients,
                             calibration: RigCalibration) -> np.ndarray:
    """K of the selected bins on the θ nodes, its columns × the screen response T(θ_node).

    The rule of :func:`phasecat.pipelines.extract.estimate.estimate_channel`; the plain cached kernel
    when the rig has no screen response.

    Parameters
    ----------
    sel : Selection
        The selected bins (``lo``, ``hi``: inner and outer radii, mm).
    nodes : numpy.ndarray
        θ nodes of the hat functions, rad.
    coef : ChannelCoefficients
        σt of the channel, mm⁻¹.
    calibration : RigCalibration
        Depth (mm), beam radius (mm) and screen response of the rig.

    Returns
    -------
    numpy.ndarray
        K (bins × nodes): bin means per unit σs·p at the nodes.
    """
    from phasecat.pipelines.calibration.response import response_function

    K = kernel_for_bins(sel.lo, sel.hi, nodes, depth_mm=float(calibration.depth_mm), sigma_t=float(coef.sigma_t),
                        beam_radius_mm=float(calibration.beam_radius_mm))
    fn = response_function(calibration.screen_response)
    if fn is None:
        return K
    return K * np.asarray(fn(np.asarray(nodes, float)), float)[None, :]


def simulate_ms_profile(
    theta: np.ndarray,
    values: np.ndarray,
    *,
    channel: str,
    coef: ChannelCoefficients,
    calibration: RigCalibration,
    edges_mm: np.ndarray,
    photons: int,
    seed: int,
) -> tuple[np.ndarray, np.ndarray]:
    """E_ms of the tabulated phase function on the profile's annuli, traced by the photon engine.

    Parameters
    ----------
    theta, values : numpy.ndarray
        The phase function p(θ) as a table: θ in rad, p in sr⁻¹ (negative values count as 0).
    channel : str
        Channel name of the medium.
    coef : ChannelCoefficients
        σt and σs, mm⁻¹.
    calibration : RigCalibration
        Depth (mm), beam radius (mm), refractive index and screen response of the rig.
    edges_mm : numpy.ndarray
        Annulus edges, mm, uniform from 0.
    photons : int
        Photons to trace.
    seed : int
        Seed of the tracer (the same seed gives common random numbers).

    Returns
    -------
    tuple of numpy.ndarray
        (E_ms, its standard error) per annulus, per unit beam power (mm⁻²).
    """
    from phasecat.pipelines.calibration.response import tracer_weights
    from phasecat.pipelines.phase import TabulatedPhase
    from phasecat.pipelines.photon import Beam, Medium, SlabScene, simulate
    from phasecat.pipelines.photon.tally import smooth_radial

    phase = TabulatedPhase(theta, np.clip(values, 0.0, None))
    rho = float(calibration.beam_radius_mm)
    beam = Beam("tophat", rho) if rho > 0 else Beam()
    n_med = float(calibration.n_medium)
    # Tally half as far again past the last annulus: the running mean is one-sided in the last bins,
    # and a falling E_ms would be biased high exactly at the largest measured angles.
    n_bins = int(edges_mm.size - 1)
    extra = max(1, n_bins // 2)
    width = float(edges_mm[-1]) / n_bins
    scene = SlabScene(
        depth_mm=float(calibration.depth_mm),
        media=(Medium(channel=channel, sigma_t=float(coef.sigma_t), sigma_s=float(coef.sigma_s), phase=phase),),
        n_above=1.0 if n_med == 1.0 else 1.0, n_medium=n_med, n_below=n_med,
        beam=beam, r_max_mm=width * (n_bins + extra), bins=n_bins + extra,
        screen_response=tracer_weights(calibration),  # the screen's T at each hit's incidence angle
    )
    out = simulate(scene, photons=int(photons), seed=int(seed), engine="mc")
    ch = out.channels[0]
    e_ms, err = smooth_radial(np.asarray(ch.radial[2], float), np.asarray(ch.radial_stderr[2], float))
    return e_ms[:n_bins], err[:n_bins]


def path_scene(channel: str, coef: ChannelCoefficients, calibration: RigCalibration, edges_mm: np.ndarray,
               phase: Any) -> Any:
    """The slab scene whose photon paths the Gauss–Newton fit records (tally to 1.5 × the last edge, mm)."""
    from phasecat.pipelines.calibration.response import tracer_weights
    from phasecat.pipelines.photon import Beam, Medium, SlabScene

    rho = float(calibration.beam_radius_mm)
    n_bins = int(edges_mm.size - 1)
    extra = max(1, n_bins // 2)  # the running mean is one-sided in the last bins: tally further
    width = float(edges_mm[-1]) / n_bins
    n_med = float(calibration.n_medium)
    return SlabScene(
        depth_mm=float(calibration.depth_mm),
        media=(Medium(channel=channel, sigma_t=float(coef.sigma_t), sigma_s=float(coef.sigma_s), phase=phase),),
        n_above=1.0, n_medium=n_med, n_below=n_med, beam=Beam("tophat", rho) if rho > 0 else Beam(),
        r_max_mm=width * (n_bins + extra), bins=n_bins + extra,
        # every path's screen weight × T at its incidence angle, as in the OpenCL tally
        screen_response=tracer_weights(calibration),
    )
