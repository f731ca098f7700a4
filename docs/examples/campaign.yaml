# An example campaign manifest: copy it into the campaign's folder, next to the rigs' calibration files
# and the frames, and edit it.  Paths are relative to this file's folder and must stay inside it.
# `phasecat campaign validate campaign.yaml` checks it; docs/campaigns.md describes every field.
campaign: 2026-12-milk
channels: [R, G, B]
media:
  - slug: milk-diluted
    name: Whole milk, diluted 1:400
    description: UHT whole milk (3.5 % fat) in deionised water
    tags: [milk, dairy]
    conditions: {temperature_c: 21.5, dilution: 400, base: "whole milk, 3.5 % fat", camera: "rig-1 camera, RAW"}
    # σt, σs per channel (R, G, B) in mm⁻¹, from `phasecat calibrate coefficients` against clear water
    coefficients: {sigma_t: [0.0049, 0.0051, 0.0051], sigma_s: [0.00452, 0.00452, 0.00452]}
rigs:
  - {id: rig-1, calibration: rig-1.yaml, description: "10 mm cell, camera 300 mm under the screen"}
captures:
  - medium: milk-diluted
    rig: rig-1
    frames: "frames/rig-1/milk/*.dng"
    conditions: {temperature_c: 22.0}     # where this capture differs from the medium's conditions
extraction: {method: inverse, ms_correction: auto}
consistency: {chi2_threshold: 2.0, min_rigs: 3}
