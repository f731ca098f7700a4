"""RAW and linear-image input: DNG round trips through LibRaw, OpenImageIO images, arrays, bad files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines.rawio import (
    CHANNEL_INDEX,
    LinearFrame,
    RawFrame,
    cfa_channel_map,
    frame_from_array,
    load_frame,
    read_linear_image,
    read_raw,
    write_dng,
)

BLACKS = {"R": 500, "G": 513, "B": 530}


def _mosaic(seed: int, shape: tuple[int, int] = (64, 90)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 16384, size=shape, dtype=np.uint16)


@pytest.mark.parametrize("pattern", ["RGGB", "BGGR", "GRBG", "GBRG"])
def test_dng_round_trip_is_bit_exact_through_libraw(tmp_path: Path, pattern: str) -> None:
    cfa = _mosaic(1)
    path = write_dng(tmp_path / "f.dng", cfa, cfa_pattern=pattern, black_level=BLACKS, white_level=16383,
                     exposure_time_s=1 / 30, camera_model="Test Cam 14")
    frame = read_raw(path)
    assert frame.cfa.dtype == np.uint16
    assert np.array_equal(frame.cfa, cfa), "raw_image_visible differs from the mosaic written"
    assert np.array_equal(frame.channel_map, cfa_channel_map(pattern, *cfa.shape)), "CFA colours differ"
    assert frame.white_level == 16383
    assert frame.black_levels == {c: float(v) for c, v in BLACKS.items()}
    assert frame.exposure_time_s == pytest.approx(1 / 30, rel=1e-12)
    assert frame.camera_model == "Test Cam 14"
    # per-sample black follows each sample's own colour
    black = frame.black_per_sample()
    for c, v in BLACKS.items():
        assert np.all(black[frame.channel_mask(c)] == v)
    lin = frame.linear()
    assert lin.dtype == np.float32
    np.testing.assert_array_equal(lin, cfa.astype(np.float32) - black)
    assert set(frame.channels) == {"R", "G", "B"}


def test_raw_bytes_and_saturation_mask(tmp_path: Path) -> None:
    cfa = _mosaic(2, (40, 40))
    cfa[5, 7] = 16383
    cfa[6, 7] = 16300
    path = write_dng(tmp_path / "s.dng", cfa, black_level=512, exposure_time_s=0.01)
    frame = read_raw(path.read_bytes())
    assert frame.source == "<bytes>"
    assert np.array_equal(frame.cfa, cfa)
    assert frame.saturated()[5, 7] and not frame.saturated()[6, 7]
    assert frame.saturated(margin=100)[6, 7]
    assert frame.saturated().sum() == np.count_nonzero(cfa >= 16383)


def test_frame_arrays_are_read_only(tmp_path: Path) -> None:
    frame = read_raw(write_dng(tmp_path / "r.dng", _mosaic(3, (30, 30)), black_level=0))
    with pytest.raises(ValueError):
        frame.cfa[0, 0] = 1


@pytest.mark.parametrize("cut", [0.5, 0.98])
def test_truncated_dng_is_a_clear_error(tmp_path: Path, cut: float) -> None:
    data = write_dng(tmp_path / "t.dng", _mosaic(4), black_level=512).read_bytes()
    bad = tmp_path / "truncated.dng"
    bad.write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(ValueError, match="truncated.dng"):
        read_raw(bad)


def test_corrupt_and_unsupported_files_are_clear_errors(tmp_path: Path) -> None:
    junk = tmp_path / "junk.nef"
    junk.write_bytes(np.random.default_rng(5).integers(0, 256, 20000, dtype=np.uint8).tobytes())
    with pytest.raises(ValueError, match="junk.nef"):
        read_raw(junk)
    text = tmp_path / "notes.cr2"
    text.write_text("not a raw file\n" * 100)
    with pytest.raises(ValueError, match=r"notes\.cr2.*unsupported"):
        read_raw(text)
    with pytest.raises(FileNotFoundError):
        read_raw(tmp_path / "missing.dng")


def test_exposure_time_from_sidecar_when_the_file_has_none(tmp_path: Path) -> None:
    path = write_dng(tmp_path / "x_e1.dng", _mosaic(6, (30, 30)), black_level=0)
    assert read_raw(path).exposure_time_s is None
    sidecar = tmp_path / "x.json"
    sidecar.write_text(json.dumps({"frames": [{"file": "x_e0.dng", "exposure_time_s": 0.01},
                                              {"file": "x_e1.dng", "exposure_time_s": 0.04}]}))
    assert read_raw(path, sidecar=sidecar).exposure_time_s == 0.04
    assert read_raw(path, exposure_time_s=0.5).exposure_time_s == 0.5


def test_write_dng_refuses_what_libraw_cannot_represent(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="whole number"):
        write_dng(tmp_path / "a.dng", _mosaic(7), black_level=512.5)
    with pytest.raises(ValueError, match="at least 22"):
        write_dng(tmp_path / "b.dng", _mosaic(7, (10, 40)))
    with pytest.raises(ValueError, match="uint16"):
        write_dng(tmp_path / "c.dng", _mosaic(7).astype(np.float32))
    with pytest.raises(ValueError, match="Bayer"):
        write_dng(tmp_path / "d.dng", _mosaic(7), cfa_pattern="RRGB")


# --- OpenImageIO linear images ----------------------------------------------------------------


def _write_oiio(path: Path, pixels: np.ndarray, fmt: str, names: list[str] | None = None) -> None:
    import OpenImageIO as oiio

    h, w, c = pixels.shape
    spec = oiio.ImageSpec(w, h, c, fmt)
    if names is not None:
        spec.channelnames = tuple(names)
    out = oiio.ImageOutput.create(str(path))
    assert out is not None, oiio.geterror()
    assert out.open(str(path), spec), out.geterror()
    assert out.write_image(pixels), out.geterror()
    out.close()


def test_linear_rgb_tiff_maps_r_g_b(tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    pix = rng.uniform(0, 5, size=(24, 30, 3)).astype(np.float32)
    path = tmp_path / "lin.tif"
    _write_oiio(path, pix, "float")
    frame = read_linear_image(path)
    assert isinstance(frame, LinearFrame) and frame.channels == ("R", "G", "B")
    for c, i in CHANNEL_INDEX.items():
        np.testing.assert_array_equal(frame.linear(c), pix[:, :, i])
        assert frame.channel_mask(c).all()
    assert frame.white_level is None  # float data does not clip
    only_g = read_linear_image(path, channels=("G",))
    np.testing.assert_array_equal(only_g.linear("G"), pix[:, :, 1])


def test_single_channel_exr_is_every_channel(tmp_path: Path) -> None:
    pix = np.linspace(0, 100, 20 * 26, dtype=np.float32).reshape(20, 26, 1)
    path = tmp_path / "grey.exr"
    _write_oiio(path, pix, "float", ["Y"])
    frame = load_frame(path)
    assert isinstance(frame, LinearFrame)
    for c in ("R", "G", "B"):
        np.testing.assert_allclose(frame.linear(c), pix[:, :, 0], rtol=0, atol=0)


def test_exr_channels_are_picked_by_name(tmp_path: Path) -> None:
    pix = np.stack([np.full((8, 9), v, np.float32) for v in (3.0, 1.0, 2.0, 0.5)], axis=2)
    path = tmp_path / "bgra.exr"
    _write_oiio(path, pix, "float", ["B", "R", "G", "A"])
    frame = read_linear_image(path)
    assert float(frame.linear("R")[0, 0]) == 1.0
    assert float(frame.linear("G")[0, 0]) == 2.0
    assert float(frame.linear("B")[0, 0]) == 3.0


def test_uint16_png_reads_normalised_and_clips_at_one(tmp_path: Path) -> None:
    pix = np.array([[0, 1000, 65535]] * 4, dtype=np.uint16)[:, :, None].repeat(3, axis=2)
    path = tmp_path / "lin16.png"
    _write_oiio(path, pix, "uint16")
    frame = read_linear_image(path)
    np.testing.assert_allclose(frame.linear("R")[0], [0.0, 1000 / 65535, 1.0], rtol=1e-6)
    assert frame.white_level == 1.0
    assert frame.saturated()[0].tolist() == [False, False, True]


def test_nan_pixels_and_broken_images_are_clear_errors(tmp_path: Path) -> None:
    pix = np.ones((10, 12, 1), np.float32)
    pix[3, 4, 0] = np.nan
    path = tmp_path / "nan.exr"
    _write_oiio(path, pix, "float")
    with pytest.raises(ValueError, match=r"nan\.exr.*NaN"):
        read_linear_image(path)
    good = tmp_path / "good.exr"
    _write_oiio(good, np.ones((64, 64, 3), np.float32), "float")
    broken = tmp_path / "broken.exr"
    broken.write_bytes(good.read_bytes()[:300])
    with pytest.raises(ValueError, match=r"broken\.exr"):
        read_linear_image(broken)
    with pytest.raises(ValueError, match=r"nan_array"):
        frame_from_array(pix, source="nan_array")


# --- arrays ---------------------------------------------------------------------------------


def test_arrays_as_mosaic_or_linear_image() -> None:
    cfa = _mosaic(9, (6, 8))
    raw = frame_from_array(cfa, cfa_pattern="GRBG", black_level={"R": 10, "G": 20, "B": 30})
    assert isinstance(raw, RawFrame)
    assert raw.channel_map[0, :2].tolist() == [1, 0] and raw.channel_map[1, :2].tolist() == [2, 1]
    np.testing.assert_array_equal(raw.linear()[0, 1], np.float32(cfa[0, 1]) - 10)
    np.testing.assert_array_equal(raw.linear()[1, 0], np.float32(cfa[1, 0]) - 30)
    assert raw.white_level == 65535
    grey = load_frame(np.ones((5, 7)))
    assert isinstance(grey, LinearFrame) and grey.channels == ("R", "G", "B")
    rgb = frame_from_array(np.dstack([np.full((3, 4), v) for v in (1, 2, 3)]))
    assert float(rgb.linear("B")[0, 0]) == 3.0
    with pytest.raises(ValueError, match="channel must be one of"):
        frame_from_array(np.ones((3, 4)), channels=("X",))
