"""Bad input gets a clear ValueError (naming the file or field) and the CLI leaves no partial output;
good inputs of every kind (DNG files, bytes, decoded frames, linear TIFF, arrays, brackets, archives,
dark frames) give the same curve."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines.extract import extract_frame_set
from phasecat.pipelines.rawio import frame_from_array, read_raw, write_dng
from phasecat.schemas import ExtractionOptions, ExtractionResult, RigCalibration
from phasecat.services.cli import main
from phasecat.testing.captures import Capture, errors, make_capture, rms

CAL = RigCalibration(rig_id="t", depth_mm=50.0, pixel_pitch_mm=0.1, beam_radius_mm=0.5)
OPTS = ExtractionOptions(ms_correction="off", channels=["G"])


@pytest.fixture(scope="module")
def cap(tmp_path_factory: pytest.TempPathFactory) -> Capture:
    return make_capture(tmp_path_factory.mktemp("good"), phase="hg:0.9", tau=0.2, size=(400, 300),
                        center=(210.4, 140.7), seed=5)


def _dng(path: Path, cfa: np.ndarray, t: float = 0.04) -> Path:
    return write_dng(path, cfa.astype(np.uint16), black_level=512, white_level=16383, exposure_time_s=t)


def _extract(frames: list, **kw: object) -> ExtractionResult:
    return extract_frame_set(frames, calibration=CAL, options=OPTS, **kw)  # type: ignore[arg-type]


def test_truncated_and_corrupt_raw(cap: Capture, tmp_path: Path) -> None:
    data = cap.frames[0].read_bytes()
    short = tmp_path / "short.dng"
    short.write_bytes(data[: len(data) // 3])
    with pytest.raises(ValueError, match="short.dng"):
        _extract([short])
    junk = tmp_path / "junk.dng"
    junk.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(ValueError, match="junk.dng"):
        _extract([junk])
    with pytest.raises(ValueError):
        _extract([data[:1000]])


def test_dark_saturated_beamless_frames(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    dark = 512 + rng.normal(0, 2, (300, 400))
    with pytest.raises(ValueError, match="all dark"):
        _extract([_dng(tmp_path / "dark.dng", np.clip(np.rint(dark), 0, 16383))])
    with pytest.raises(ValueError, match="saturated"):
        _extract([_dng(tmp_path / "sat.dng", np.full((300, 400), 16383))])
    flat = 512 + rng.poisson(3000, (300, 400))  # lit, but no beam anywhere
    with pytest.raises(ValueError, match="no beam"):
        _extract([_dng(tmp_path / "flat.dng", flat)])


def test_bracket_mismatch_negative_depth_nan(cap: Capture, tmp_path: Path) -> None:
    fr = read_raw(cap.frames[0])
    small = _dng(tmp_path / "small.dng", np.asarray(fr.cfa)[:200, :300])
    with pytest.raises(ValueError, match="does not match"):
        _extract([cap.frames[0], small], exposure_times_s=[0.04, 0.01])
    with pytest.raises(ValueError, match="depth_mm"):
        RigCalibration(rig_id="t", depth_mm=-5.0, pixel_pitch_mm=0.1)
    img = np.asarray(fr.cfa, float) - 512.0
    img[10, 20] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        _extract([img])
    with pytest.raises(ValueError, match="exposure"):
        _extract([cap.frames[0], cap.frames[0]], exposure_times_s=[0.04, -1.0])


def test_cli_failure_leaves_no_output(cap: Capture, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "res.json"
    plot = tmp_path / "res.png"
    junk = tmp_path / "junk.dng"
    junk.write_bytes(b"not a raw file" * 100)
    rc = main(["extract", str(junk), "--depth-mm", "50", "--pixel-pitch-mm", "0.1", "--out", str(out),
               "--plot", str(plot), "--no-progress"])
    assert rc == 2 and "junk.dng" in capsys.readouterr().err
    rc = main(["extract", str(cap.frames[0]), "--depth-mm", "-50", "--pixel-pitch-mm", "0.1", "--out", str(out),
               "--no-progress"])
    assert rc == 2 and "depth" in capsys.readouterr().err
    assert not out.exists() and not plot.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".res")], "temporary files left behind"


def test_cli_bracket_archive_and_truth(cap: Capture, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bracket = make_capture(tmp_path / "b", phase="hg:0.9", tau=0.2, size=(400, 300), center=(180.2, 160.9),
                           exposures=(1 / 400, 1 / 25), seed=7)
    archive = tmp_path / "bracket.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        for f in bracket.frames:
            zf.write(f, f.name)
    out = tmp_path / "r.json"
    plot = tmp_path / "r.png"
    rc = main([
        "extract", str(archive), "--depth-mm", "50", "--pixel-pitch-mm", "0.1", "--beam-radius-mm", "0.5",
        "--sigma-t", "0.004", "--sigma-s", "0.0036", "--channels", "R,G", "--ms-correction", "off",
        "--truth", str(bracket.sidecar), "--out", str(out), "--plot", str(plot), "--no-progress", "--json",
    ])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)  # --json: the machine-readable summary
    res = ExtractionResult.model_validate_json(out.read_text())
    assert [t.channel.value for t in res.channels] == ["R", "G"]
    assert plot.stat().st_size > 10_000
    for ch in ("R", "G"):
        assert summary["channels"][ch]["rms_rel_error_measured"] < 0.03, summary


def test_every_input_kind_gives_the_same_curve(cap: Capture, tmp_path: Path) -> None:
    """DNG path, bytes, decoded RawFrame, CFA array, linear TIFF (one channel → every channel): the
    same samples give the same G curve (the TIFF has no CFA, so its curve is close, not identical)."""
    import tifffile

    ref = _extract([cap.frames[0]])
    fr = read_raw(cap.frames[0])
    same = [
        _extract([cap.frames[0].read_bytes()]),
        _extract([fr]),
        _extract([frame_from_array(np.asarray(fr.cfa), cfa_pattern="RGGB", black_level=512, white_level=16383,
                                   exposure_time_s=fr.exposure_time_s)]),
    ]
    for r in same:
        assert np.allclose(r.table("G").values_array(), ref.table("G").values_array(), rtol=1e-9)
    lin = np.asarray(fr.cfa, np.float32) - 512.0
    tif = tmp_path / "lin.tif"
    tifffile.imwrite(tif, lin)
    r_lin = extract_frame_set([tif], calibration=CAL, options=ExtractionOptions(ms_correction="off", channels=["R", "B"]))
    e = errors(r_lin, cap, "B")
    assert rms(e["rel"]) < 0.05, f"linear TIFF read as every channel: rms {rms(e['rel']):.3f}"
    # an RGB image maps R, G, B plane by plane: scale the planes differently, the curves stay the same
    rgb = np.stack([lin * 0.5, lin, lin * 2.0], axis=2)
    r_rgb = extract_frame_set([rgb], calibration=CAL, options=ExtractionOptions(ms_correction="off"))
    for ch in ("R", "G", "B"):
        assert np.allclose(r_rgb.table(ch).values_array(), r_rgb.table("G").values_array(), rtol=0.05, atol=1e-3)


def test_dark_frame_is_subtracted(tmp_path: Path) -> None:
    """A dark frame with a fixed pattern (amplifier glow ramp, hot columns) replaces the black level."""
    cap = make_capture(tmp_path, phase="hg:0.9", tau=0.2, size=(400, 300), center=(200.2, 150.6), seed=9)
    fr = read_raw(cap.frames[0])
    pattern = np.tile(np.linspace(0.0, 30.0, fr.shape[1]), (fr.shape[0], 1))  # glow ramp, DN
    pattern[:, ::37] += 40.0  # hot columns
    raw = np.clip(np.asarray(fr.cfa, float) + pattern, 0, 16383)
    hot = _dng(tmp_path / "hot.dng", raw, 0.04)
    dark = _dng(tmp_path / "dark.dng", np.clip(512 + pattern + np.random.default_rng(2).normal(0, 2, fr.shape), 0, 16383))
    clean = _extract([hot], dark=dark)
    dirty = _extract([hot])
    e_clean = rms(errors(clean, cap, "G")["rel"])
    e_dirty = rms(errors(dirty, cap, "G")["rel"])
    assert e_clean < 0.03 and e_clean < 0.5 * e_dirty, f"with dark {e_clean:.4f}, without {e_dirty:.4f}"
