"""Image codecs: raw encodings, CompressedImage and compressedDepth vectors built from the ROS format
description (header packed by hand, PNG by cv2, RVL by a word-level reference), round trips, errors."""

from __future__ import annotations

import struct
import warnings

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from vico.datasets import codecs
from vico.datasets.codecs import (
    decode_color,
    decode_compressed_color,
    decode_compressed_depth,
    decode_depth,
    decode_rvl,
    encode_compressed_color,
    encode_compressed_depth,
    encode_depth_16uc1,
    encode_rvl,
    inverse_depth_parameters,
)
from vico.datasets.errors import LogError

H, W = 12, 16

# ----------------------------------------------------------------------------- references


def reference_rvl_encode(values: NDArray[np.uint16]) -> bytes:
    """RvlCodec::CompressRVL transcribed word by word (int32 words, nibbles from the top)."""
    words: list[int] = []
    word = 0
    written = 0

    def vle(value: int) -> None:
        nonlocal word, written
        while True:
            nibble = value & 0x7
            value >>= 3
            if value:
                nibble |= 0x8
            word = ((word << 4) | nibble) & 0xFFFFFFFF
            written += 1
            if written == 8:
                words.append(word)
                word = 0
                written = 0
            if not value:
                break

    data = [int(v) for v in np.asarray(values).reshape(-1)]
    i, previous, end = 0, 0, len(data)
    while i != end:
        zeros = 0
        while i != end and data[i] == 0:
            i += 1
            zeros += 1
        vle(zeros)
        nonzeros = 0
        while i + nonzeros != end and data[i + nonzeros] != 0:
            nonzeros += 1
        vle(nonzeros)
        for _ in range(nonzeros):
            current = data[i]
            i += 1
            delta = current - previous
            vle((delta << 1) ^ (delta >> 31))
            previous = current
    if written:
        words.append((word << (4 * (8 - written))) & 0xFFFFFFFF)
    return struct.pack(f"<{len(words)}I", *words)


def reference_rvl_decode(data: bytes, n: int) -> list[int]:
    """RvlCodec::DecompressRVL transcribed (for valid input only)."""
    words = list(struct.unpack(f"<{len(data) // 4}I", data))
    state = {"word": 0, "left": 0, "next": 0}

    def vle() -> int:
        value, bits = 0, 29
        while True:
            if not state["left"]:
                state["word"] = words[state["next"]]
                state["next"] += 1
                state["left"] = 8
            nibble = state["word"] & 0xF0000000
            value |= ((nibble << 1) & 0xFFFFFFFF) >> bits
            state["word"] = (state["word"] << 4) & 0xFFFFFFFF
            state["left"] -= 1
            bits -= 3
            if not nibble & 0x80000000:
                return value

    out: list[int] = []
    previous = 0
    while len(out) < n:
        out.extend([0] * vle())
        for _ in range(vle()):
            positive = vle()
            previous = (previous + ((positive >> 1) ^ -(positive & 1))) & 0xFFFF
            out.append(previous)
    return out


def header(fmt: int, a: float, b: float) -> bytes:
    """compressed_depth_image_transport::ConfigHeader {int format; float depthParam[2];}."""
    return struct.pack("<iff", fmt, a, b)


def rvl_payload(values: NDArray[np.uint16]) -> bytes:
    rows, cols = values.shape
    return struct.pack("<II", cols, rows) + reference_rvl_encode(values)


def png(image: NDArray[np.integer]) -> bytes:
    ok, buf = cv2.imencode(".png", image)
    assert ok
    return buf.tobytes()


def smooth_rgb(seed: int = 0) -> NDArray[np.uint8]:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W]
    base = np.stack([xx * 12, yy * 15, (xx + yy) * 7], axis=-1).astype(np.int64)
    return np.clip(base + rng.integers(0, 4, base.shape), 0, 255).astype(np.uint8)


def depth_mm(seed: int = 0) -> NDArray[np.uint16]:
    rng = np.random.default_rng(seed)
    mm = rng.integers(300, 9000, (H, W)).astype(np.uint16)
    mm[rng.random((H, W)) < 0.15] = 0
    mm[0, :3] = 0
    mm[-1, -2:] = 0
    return mm


def padded(rows: NDArray[np.uint8], pad: int, seed: int = 1) -> bytes:
    """Rows of bytes with ``pad`` garbage bytes after each (row padding of a ``step``)."""
    garbage = np.random.default_rng(seed).integers(0, 256, (rows.shape[0], pad), dtype=np.uint8)
    return np.concatenate([rows, garbage], axis=1).tobytes()


# ----------------------------------------------------------------------------- raw colour


def test_rgb8_is_a_read_only_zero_copy_view() -> None:
    rgb = smooth_rgb()
    data = rgb.tobytes()
    out = decode_color("rgb8", H, W, W * 3, data)
    np.testing.assert_array_equal(out, rgb)
    assert np.shares_memory(out, np.frombuffer(data, np.uint8))
    assert not out.flags.writeable
    # a writable buffer (bytearray, or the numpy array rosbags gives) is viewed read-only too
    arr = np.frombuffer(bytearray(data), np.uint8)
    view = decode_color("rgb8", H, W, W * 3, arr)
    assert np.shares_memory(view, arr)
    assert not view.flags.writeable
    assert arr.flags.writeable


def channels(rgb: NDArray[np.uint8], order: str) -> NDArray[np.uint8]:
    """The image in a channel order given by letters, alpha = 200 (built without cv2)."""
    planes = {"r": rgb[..., 0], "g": rgb[..., 1], "b": rgb[..., 2]}
    planes["a"] = np.full(rgb.shape[:2], 200, np.uint8)
    return np.stack([planes[c] for c in order], axis=-1)


@pytest.mark.parametrize(
    ("encoding", "order"),
    [("rgb8", "rgb"), ("bgr8", "bgr"), ("8UC3", "bgr"), ("rgba8", "rgba"), ("bgra8", "bgra")],
)
@pytest.mark.parametrize("pad", [0, 5])
def test_colour_encodings_and_row_padding(encoding: str, order: str, pad: int) -> None:
    rgb = smooth_rgb()
    src = channels(rgb, order).reshape(H, -1)
    out = decode_color(encoding, H, W, src.shape[1] + pad, padded(src, pad))
    assert out.shape == (H, W, 3)
    assert out.dtype == np.uint8
    assert out.flags.c_contiguous
    np.testing.assert_array_equal(out, rgb)


def test_mono8_is_replicated() -> None:
    grey = smooth_rgb()[..., 0]
    out = decode_color("mono8", H, W, W + 3, padded(grey, 3))
    np.testing.assert_array_equal(out, np.repeat(grey[..., None], 3, axis=2))


@pytest.mark.parametrize("bigendian", [False, True])
def test_mono16_keeps_the_high_byte(bigendian: bool) -> None:
    values = np.array([[0x0000, 0x00FF, 0x0100, 0xABCD], [0xFFFF, 0x1234, 0x8000, 0x7FFF]])
    fmt = ">" if bigendian else "<"
    rows = [b"".join(struct.pack(f"{fmt}H", int(v)) for v in row) + b"\x99" for row in values]
    out = decode_color("mono16", 2, 4, 9, b"".join(rows), bigendian)
    high = np.array([[0x00, 0x00, 0x01, 0xAB], [0xFF, 0x12, 0x80, 0x7F]], np.uint8)
    np.testing.assert_array_equal(out, np.repeat(high[..., None], 3, axis=2))


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (
            ("yuv422", 2, 2, 4, b"\0" * 8),
            r"^unknown image encoding 'yuv422' \(colour encodings: rgb8, ",
        ),
        (("16UC1", 2, 2, 4, b"\0" * 8), r"^image encoding '16UC1' is depth, not colour"),
        (
            ("rgb8", 2, 2, 5, b"\0" * 10),
            r"^image step 5 is shorter than one row of 2 rgb8 pixels \(6 bytes\)$",
        ),
        (
            ("rgb8", 2, 2, 6, b"\0" * 11),
            r"^image data has 11 bytes, expected height 2 x step 6 = 12$",
        ),
        (
            ("rgb8", 2, 2, 6, b"\0" * 13),
            r"^image data has 13 bytes, expected height 2 x step 6 = 12$",
        ),
        (("mono8", 0, 4, 4, b""), r"^image size 4x0 is empty$"),
        (("mono8", 1, 2, 2, "ab"), r"^image data is not a byte buffer \(str"),
    ],
)
def test_colour_errors(args: tuple[object, ...], match: str) -> None:
    with pytest.raises(LogError, match=match):
        decode_color(*args)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- raw depth


@pytest.mark.parametrize("encoding", ["16UC1", "mono16"])
@pytest.mark.parametrize("bigendian", [False, True])
def test_16bit_depth_units(encoding: str, bigendian: bool) -> None:
    values = [0, 1, 999, 1000, 4321, 65535]
    fmt = ">" if bigendian else "<"
    row = struct.pack(f"{fmt}6H", *values) + b"\x01\x02\x03"  # 3 bytes of padding: step 15
    out = decode_depth(encoding, 2, 6, 15, row * 2, bigendian)
    assert out.dtype == np.float32
    assert out.shape == (2, 6)
    decimal = np.array([np.nan, 0.001, 0.999, 1.0, 4.321, 65.535], np.float32)
    np.testing.assert_array_max_ulp(out, np.stack([decimal, decimal]), maxulp=1)
    assert np.isnan(out[:, 0]).all()
    assert out[0, 3] == 1.0


def test_16bit_depth_scale_tum() -> None:
    data = struct.pack("<3H", 5000, 2500, 0)
    out = decode_depth("16UC1", 1, 3, 6, data, depth_scale_m=1 / 5000)
    np.testing.assert_array_equal(out, np.array([[1.0, 0.5, np.nan]], np.float32))


def test_16bit_conversion_of_every_value() -> None:
    units = np.arange(65536, dtype=np.uint16).reshape(256, 256)
    out = decode_depth("16UC1", 256, 256, 512, units.tobytes())
    exact = units.astype(np.float64) * 0.001
    assert np.isnan(out[0, 0])
    assert not np.isnan(out.reshape(-1)[1:]).any()
    # float32(units) * float32(0.001): within one ulp of the correctly rounded product
    np.testing.assert_array_max_ulp(
        out.reshape(-1)[1:], exact.reshape(-1)[1:].astype(np.float32), maxulp=1
    )
    assert np.abs(out.reshape(-1)[1:] - exact.reshape(-1)[1:]).max() < 7.7e-6  # [m]: 1 ulp at 64 m
    # each unit count comes back from its metres
    np.testing.assert_array_equal(encode_depth_16uc1(out), units)


@pytest.mark.parametrize("bigendian", [False, True])
def test_32fc1_metres_and_invalid_values(bigendian: bool) -> None:
    values = [1.5, 0.0, -2.0, np.inf, -np.inf, np.nan, 3.25e-3, 80.0]
    fmt = ">" if bigendian else "<"
    row = struct.pack(f"{fmt}8f", *values) + b"\xff"  # odd step: unaligned rows
    out = decode_depth("32FC1", 3, 8, 33, row * 3, bigendian)
    assert out.dtype == np.float32
    assert out.dtype.isnative
    expected = np.array([1.5, np.nan, np.nan, np.nan, np.nan, np.nan, 3.25e-3, 80.0], np.float32)
    np.testing.assert_array_equal(out, np.stack([expected] * 3))


def test_32fc1_signalling_nans_decode_quietly() -> None:
    bits = [0x7F800001, 0xFF800001, 0x7FC00000, 0x3F800000, 0x80000000]  # sNaN, -sNaN, NaN, 1, -0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = decode_depth("32FC1", 1, 5, 20, struct.pack("<5I", *bits))
    np.testing.assert_array_equal(out, [[np.nan, np.nan, np.nan, 1.0, np.nan]])


def test_depth_errors() -> None:
    with pytest.raises(LogError, match=r"^image encoding 'rgb8' is colour, not depth"):
        decode_depth("rgb8", 1, 1, 3, b"abc")
    with pytest.raises(
        LogError,
        match=r"^unknown image encoding '16SC1' \(depth encodings: 16UC1, mono16, 32FC1\)$",
    ):
        decode_depth("16SC1", 1, 1, 2, b"ab")
    with pytest.raises(LogError, match=r"^image data has 3 bytes, expected height 1 x step 4 = 4$"):
        decode_depth("16UC1", 1, 2, 4, b"abc")
    with pytest.raises(LogError, match=r"^depth scale must be a positive number"):
        decode_depth("16UC1", 1, 1, 2, b"ab", depth_scale_m=0.0)


def test_encode_depth_16uc1() -> None:
    metres = np.array([[1.0, 1.0004, 1.0006, 0.0, -1.0, np.nan, np.inf, 70.0, 1e-5, 1e308]])
    out = encode_depth_16uc1(metres)
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, [[1000, 1000, 1001, 0, 0, 0, 0, 65535, 1, 65535]])
    assert encode_depth_16uc1(np.array([1.0]), depth_scale_m=1 / 5000)[0] == 5000


def test_16uc1_round_trip_is_bit_exact() -> None:
    mm = depth_mm()
    metres = decode_depth("16UC1", H, W, 2 * W, mm.tobytes())
    np.testing.assert_array_equal(encode_depth_16uc1(metres), mm)
    again = decode_depth("16UC1", H, W, 2 * W, encode_depth_16uc1(metres).tobytes())
    np.testing.assert_array_equal(again, metres)


# ----------------------------------------------------------------------------- CompressedImage


def bgr_png_jpeg(rgb: NDArray[np.uint8], ext: str, swap: bool = True) -> bytes:
    image = rgb[..., ::-1] if swap else rgb
    ok, buf = cv2.imencode(ext, np.ascontiguousarray(image), [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return buf.tobytes()


@pytest.mark.parametrize(
    "format",
    [
        "png",
        "bgr8; png compressed bgr8",
        "rgb8; png compressed bgr8",
        "bgra8; png compressed bgra8",
    ],
)
def test_compressed_png_colour_is_exact(format: str) -> None:
    rgb = smooth_rgb()
    out = decode_compressed_color(format, bgr_png_jpeg(rgb, ".png"))
    assert out.shape == (H, W, 3)
    np.testing.assert_array_equal(out, rgb)


def test_compressed_rgb_channel_order() -> None:
    """compressed_subscriber: a colour source without "compressed bgr" stores RGB channels."""
    rgb = smooth_rgb()
    data = bgr_png_jpeg(rgb, ".png", swap=False)  # RGB bytes encoded as they are
    np.testing.assert_array_equal(decode_compressed_color("rgb8; png compressed rgb8", data), rgb)
    np.testing.assert_array_equal(decode_compressed_color("rgb8; tiff compressed ", data), rgb)


@pytest.mark.parametrize(
    "format", ["jpeg", "rgb8; jpeg compressed bgr8", "bgr8; jpeg compressed bgr8"]
)
def test_compressed_jpeg_colour(format: str) -> None:
    rgb = smooth_rgb()
    data = bgr_png_jpeg(rgb, ".jpg")
    out = decode_compressed_color(format, data)
    # what libjpeg decodes (independent call), and close to the original
    independent = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert independent is not None
    np.testing.assert_array_equal(out, independent[..., ::-1])
    assert np.abs(out.astype(int) - rgb).mean() < 4.0


def test_compressed_mono() -> None:
    grey = smooth_rgb()[..., 1]
    out = decode_compressed_color("mono8; png compressed ", png(grey))
    np.testing.assert_array_equal(out, np.repeat(grey[..., None], 3, axis=2))
    wide = (grey.astype(np.uint16) << 8) | 0x5A
    out16 = decode_compressed_color("mono16; png compressed ", png(wide))
    raw16 = decode_color("mono16", H, W, 2 * W, wide.tobytes())
    np.testing.assert_array_equal(out16, raw16)


def test_compressed_colour_without_rgb_decode_flag(monkeypatch: pytest.MonkeyPatch) -> None:
    """OpenCV < 4.11 has no IMREAD_COLOR_RGB: the decoder swaps with cvtColor instead."""
    rgb = smooth_rgb()
    data = bgr_png_jpeg(rgb, ".png")
    monkeypatch.delattr(cv2, "IMREAD_COLOR_RGB", raising=False)
    np.testing.assert_array_equal(decode_compressed_color("rgb8; png compressed bgr8", data), rgb)


def exif_orientation_jpeg(data: bytes, orientation: int) -> bytes:
    """Insert an APP1 Exif segment (TIFF header, one IFD entry: Orientation) after SOI."""
    tiff = b"II*\x00" + struct.pack("<I", 8) + struct.pack("<H", 1)
    tiff += struct.pack("<HHIHH", 0x0112, 3, 1, orientation, 0) + struct.pack("<I", 0)
    body = b"Exif\x00\x00" + tiff
    return data[:2] + b"\xff\xe1" + struct.pack(">H", len(body) + 2) + body + data[2:]


def test_exif_orientation_is_ignored_as_in_ros() -> None:
    rgb = smooth_rgb()
    data = exif_orientation_jpeg(bgr_png_jpeg(rgb, ".jpg"), orientation=6)  # "rotate 90"
    rotated = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert rotated is not None
    assert rotated.shape[:2] == (W, H)
    out = decode_compressed_color("jpeg", data)
    assert out.shape == (H, W, 3)
    assert np.abs(out.astype(int) - rgb).mean() < 4.0


@pytest.mark.parametrize("method", ["jpeg", "png"])
def test_encode_compressed_color_round_trip(method: str) -> None:
    rgb = smooth_rgb()
    fmt, data = encode_compressed_color(rgb, method, quality=95)  # type: ignore[arg-type]
    assert fmt == f"rgb8; {method} compressed bgr8"
    out = decode_compressed_color(fmt, data, expected_shape=(H, W))
    if method == "png":
        np.testing.assert_array_equal(out, rgb)
        # the PNG holds BGR as ROS's publisher writes it
        bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(bgr, rgb[..., ::-1])
    else:
        assert data[:3] == b"\xff\xd8\xff"
        assert np.abs(out.astype(int) - rgb).mean() < 4.0


def test_compressed_colour_errors() -> None:
    rgb = smooth_rgb()
    jpeg = bgr_png_jpeg(rgb, ".jpg")
    pngdata = bgr_png_jpeg(rgb, ".png")
    with pytest.raises(
        LogError, match=r"^unknown compressed image format 'h264' \(expected jpeg, png or tiff\)$"
    ):
        decode_compressed_color("h264", jpeg)
    with pytest.raises(LogError, match=r"is compressedDepth \(depth\), not colour$"):
        decode_compressed_color("16UC1; compressedDepth png", jpeg)
    with pytest.raises(LogError, match=r"holds depth \(16UC1\), not colour$"):
        decode_compressed_color("16UC1; png compressed ", pngdata)
    with pytest.raises(
        LogError, match=r"^corrupt compressed jpeg image data: OpenCV cannot decode this JPEG"
    ):
        decode_compressed_color("jpeg", jpeg[: len(jpeg) // 2])
    with pytest.raises(
        LogError, match=r"^corrupt compressed png image data: OpenCV cannot decode this PNG"
    ):
        decode_compressed_color("png", pngdata[:-20])
    broken = bytearray(pngdata)
    broken[60] ^= 0xFF  # inside IDAT: CRC mismatch
    with pytest.raises(LogError, match=r"^corrupt compressed png image data"):
        decode_compressed_color("png", bytes(broken))
    with pytest.raises(LogError, match=r"^compressed jpeg image data is empty$"):
        decode_compressed_color("jpeg", b"")
    with pytest.raises(
        LogError,
        match=r"^compressed jpeg image data is not a JPEG, PNG or TIFF image \(starts with 68656c6c6f\)$",
    ):
        decode_compressed_color("jpeg", b"hello")
    with pytest.raises(LogError, match=r"^compressed image is 16x12, expected 640x480$"):
        decode_compressed_color("jpeg", jpeg, expected_shape=(480, 640))


def test_corrupt_size_fields_are_rejected_before_decoding() -> None:
    pngdata = bytearray(bgr_png_jpeg(smooth_rgb(), ".png"))
    pngdata[16:24] = struct.pack(">II", 100_000, 100_000)
    with pytest.raises(
        LogError,
        match=r"^compressed png image size 100000x100000 exceeds the limit of 67108864 pixels$",
    ):
        decode_compressed_color("png", bytes(pngdata))
    jpeg = bytearray(bgr_png_jpeg(smooth_rgb(), ".jpg"))
    sof = jpeg.index(b"\xff\xc0")
    jpeg[sof + 5 : sof + 9] = struct.pack(">HH", 60_000, 60_000)
    with pytest.raises(
        LogError, match=r"^compressed jpeg image size 60000x60000 exceeds the limit"
    ):
        decode_compressed_color("jpeg", bytes(jpeg))


# ----------------------------------------------------------------------------- compressedDepth


def test_inverse_depth_parameters_defaults() -> None:
    # depth_quantization z0 = 100, depth_max = 10 m: A = z0 (z0 + 1), B = 1 - A / depth_max
    assert inverse_depth_parameters() == (10100.0, -1009.0)
    a, b = inverse_depth_parameters(5.0, 50.0)
    assert a == 2550.0
    assert b == np.float32(1.0) - np.float32(2550.0) / np.float32(5.0)


@pytest.mark.parametrize(
    "format",
    [
        "16UC1; compressedDepth png",
        "16UC1; compressedDepth",
        "16UC1",
        "mono16; compressedDepth png",
    ],
)
def test_compressed_depth_16uc1_png_vector(format: str) -> None:
    mm = depth_mm()
    data = header(0, 0.0, 0.0) + png(mm)
    out = decode_compressed_depth(format, data)
    np.testing.assert_array_equal(np.isnan(out), mm == 0)
    np.testing.assert_array_equal(out, decode_depth("16UC1", H, W, 2 * W, mm.tobytes()))
    np.testing.assert_array_max_ulp(out[mm > 0], (mm[mm > 0] / 1000.0).astype(np.float32), maxulp=1)


def test_compressed_depth_16uc1_ignores_uninitialised_params() -> None:
    """ROS 1 left depthParam uninitialised for 16-bit images: any bytes there, even NaN."""
    mm = depth_mm()
    data = struct.pack("<i", 0) + b"\xff\xff\xff\x7f\x12\x34\x56\x78" + png(mm)
    out = decode_compressed_depth("16UC1; compressedDepth png", data, depth_scale_m=0.002)
    np.testing.assert_array_equal(np.isnan(out), mm == 0)
    np.testing.assert_array_max_ulp(out[mm > 0], (mm[mm > 0] * 0.002).astype(np.float32), maxulp=1)


def quantize_by_hand(
    depth: NDArray[np.float32], a: float, b: float, depth_max: float
) -> NDArray[np.uint16]:
    """encodeCompressedDepthImage's loop for 32FC1, element by element in float32."""
    out = np.zeros(depth.shape, np.uint16)
    a32, b32, dmax = np.float32(a), np.float32(b), np.float32(depth_max)
    for idx, d in np.ndenumerate(depth):
        if d < dmax and d > 0:  # NaN fails the comparison, as in ROS
            q = np.float32(a32 / d + b32)
            out[idx] = int(q) if q < 65536 else 0
    return out


def metres(seed: int = 0) -> NDArray[np.float32]:
    mm = depth_mm(seed)
    return np.where(mm == 0, np.nan, mm / 1000.0 + 0.0004).astype(np.float32)


@pytest.mark.parametrize("method", ["png", "rvl"])
def test_compressed_depth_32fc1_inverse_depth_vector(method: str) -> None:
    depth = metres()
    a, b = 5000.0, -120.0  # not the defaults: the decoder must use the header's values
    q = quantize_by_hand(depth, a, b, depth_max=12.0)
    payload = png(q) if method == "png" else rvl_payload(q)
    out = decode_compressed_depth(f"32FC1; compressedDepth {method}", header(0, a, b) + payload)
    # decodeCompressedDepthImage: depthQuantA / ((float)q - depthQuantB), NaN for q == 0
    expected = np.where(q == 0, np.nan, np.float32(a) / (q.astype(np.float32) - np.float32(b)))
    np.testing.assert_array_equal(out, expected.astype(np.float32))
    # the quantization: 0 <= d' - d <= d^2 / (A - d) (inverse depth rounded down)
    valid = ~np.isnan(depth)
    err = out[valid].astype(np.float64) - depth[valid]
    bound = depth[valid].astype(np.float64) ** 2 / (a - depth[valid])
    assert np.all(np.abs(err) <= bound + 1e-6)
    assert err.mean() > 0  # rounded down in inverse depth: decoded depths lie mostly beyond


@pytest.mark.parametrize("method", ["png", "rvl"])
def test_encode_compressed_depth_32fc1_matches_ros(method: str) -> None:
    depth = metres()
    depth[1, 1] = 0.10  # too close for 16 bits with the defaults (q would be 99991)
    depth[1, 2] = 10.0  # at depth_max: invalid, as in ROS
    depth[1, 3] = 9.99
    fmt, data = encode_compressed_depth(depth, "32FC1", method)  # type: ignore[arg-type]
    assert fmt == f"32FC1; compressedDepth {method}"
    q = quantize_by_hand(depth, 10100.0, -1009.0, depth_max=10.0)
    assert data[:12] == header(0, 10100.0, -1009.0)
    if method == "rvl":
        assert data[12:] == rvl_payload(q)
    else:
        np.testing.assert_array_equal(
            cv2.imdecode(np.frombuffer(data[12:], np.uint8), cv2.IMREAD_UNCHANGED), q
        )
    out = decode_compressed_depth(fmt, data)
    assert np.isnan(out[1, 1])
    assert np.isnan(out[1, 2])
    assert abs(out[1, 3] - 9.99) <= 9.99**2 / (10100 - 9.99) + 1e-6
    np.testing.assert_array_equal(np.isnan(out), q == 0)
    ok = q > 0
    assert np.all(np.abs(out[ok] - depth[ok]) <= depth[ok] ** 2 / (10100 - depth[ok]) + 1e-6)


@pytest.mark.parametrize("method", ["png", "rvl"])
def test_encode_compressed_depth_16uc1_matches_ros(method: str) -> None:
    mm = depth_mm()
    mm[2, 2] = 10_001  # beyond depth_max (10 m): ROS sets it to 0
    mm[2, 3] = 10_000
    depth = np.where(mm == 0, np.nan, mm / 1000.0)
    fmt, data = encode_compressed_depth(depth, "16UC1", method)  # type: ignore[arg-type]
    assert fmt == f"16UC1; compressedDepth {method}"
    expected_mm = mm.copy()
    expected_mm[2, 2] = 0
    assert data[:12] == header(0, 0.0, 0.0)
    if method == "rvl":
        assert data[12:] == rvl_payload(expected_mm)
    else:
        np.testing.assert_array_equal(
            cv2.imdecode(np.frombuffer(data[12:], np.uint8), cv2.IMREAD_UNCHANGED), expected_mm
        )
    out = decode_compressed_depth(fmt, data, expected_shape=(H, W))
    np.testing.assert_array_equal(encode_depth_16uc1(out), expected_mm)


def test_compressed_depth_16uc1_rvl_vector() -> None:
    mm = depth_mm(3)
    out = decode_compressed_depth("16UC1; compressedDepth rvl", header(0, 0, 0) + rvl_payload(mm))
    np.testing.assert_array_equal(out, decode_depth("16UC1", H, W, 2 * W, mm.tobytes()))


def test_header_less_compressed_depth() -> None:
    mm = depth_mm()
    out = decode_compressed_depth("16UC1; png compressed ", png(mm))
    np.testing.assert_array_equal(out, decode_depth("16UC1", H, W, 2 * W, mm.tobytes()))
    depth = metres()
    depth[0, 5] = -1.0
    ok, tiff = cv2.imencode(".tiff", depth)
    assert ok
    out = decode_compressed_depth("32FC1; tiff compressed ", tiff.tobytes())
    expected = depth.copy()
    expected[0, 5] = np.nan
    np.testing.assert_array_equal(out, expected)


def test_compressed_depth_errors() -> None:
    mm = depth_mm()
    good = header(0, 0.0, 0.0) + png(mm)
    with pytest.raises(
        LogError,
        match=r"^compressedDepth header names unknown compression format 3 \(expected 0, INV_DEPTH\)$",
    ):
        decode_compressed_depth("16UC1; compressedDepth png", header(3, 0, 0) + png(mm))
    with pytest.raises(
        LogError, match=r"^compressedDepth data is 12 bytes, no payload after its 12-byte header$"
    ):
        decode_compressed_depth("16UC1; compressedDepth png", header(0, 0, 0))
    with pytest.raises(
        LogError,
        match=r"^unknown compressedDepth format '16UC1; compressedDepth zstd' \(expected png or rvl\)$",
    ):
        decode_compressed_depth("16UC1; compressedDepth zstd", good)
    with pytest.raises(LogError, match=r"names 'rgb8', not a depth encoding"):
        decode_compressed_depth("rgb8; compressedDepth png", good)
    with pytest.raises(LogError, match=r"JPEG cannot hold depth$"):
        decode_compressed_depth("16UC1; jpeg compressed ", good)
    with pytest.raises(LogError, match=r"^compressedDepth png payload is not a PNG image"):
        decode_compressed_depth(
            "16UC1; compressedDepth png", header(0, 0, 0) + b"\xff\xd8\xff\xe0rest"
        )
    with pytest.raises(
        LogError, match=r"^compressedDepth PNG is 8-bit 1-channel, expected 16-bit single-channel$"
    ):
        decode_compressed_depth(
            "16UC1; compressedDepth png", header(0, 0, 0) + png(mm.astype(np.uint8))
        )
    with pytest.raises(LogError, match=r"^corrupt compressedDepth PNG data"):
        decode_compressed_depth("16UC1; compressedDepth png", good[:-30])
    with pytest.raises(LogError, match=r"unusable inverse-depth parameters depthQuantA=nan"):
        decode_compressed_depth(
            "32FC1; compressedDepth png", header(0, float("nan"), 1.0) + png(mm)
        )
    with pytest.raises(LogError, match=r"^compressedDepth image is 16x12, expected 640x480$"):
        decode_compressed_depth("16UC1; compressedDepth png", good, expected_shape=(480, 640))
    rvl = reference_rvl_encode(mm)
    with pytest.raises(LogError, match=r"^RVL image size 0x12 is empty$"):
        decode_compressed_depth(
            "16UC1; compressedDepth rvl", header(0, 0, 0) + struct.pack("<II", 0, H) + rvl
        )
    with pytest.raises(LogError, match=r"^RVL image size 65536x65536 exceeds the limit"):
        decode_compressed_depth(
            "16UC1; compressedDepth rvl", header(0, 0, 0) + struct.pack("<II", 65536, 65536) + rvl
        )
    with pytest.raises(
        LogError, match=r"^corrupt RVL data: the words end with \d+ of 384 values undecoded$"
    ):
        decode_compressed_depth(
            "16UC1; compressedDepth rvl", header(0, 0, 0) + struct.pack("<II", 16, 24) + rvl
        )
    with pytest.raises(
        LogError,
        match=r"^compressedDepth rvl payload is 4 bytes, shorter than its 8-byte size header$",
    ):
        decode_compressed_depth("16UC1; compressedDepth rvl", header(0, 0, 0) + b"\1\0\0\0")


# ----------------------------------------------------------------------------- RVL


def test_rvl_known_vectors() -> None:
    # zeros 2, nonzeros 2, deltas +5 (zig-zag 10 = nibbles A,1) and 0, zeros 1, nonzeros 0:
    # nibbles 2 2 A 1 0 1 0 (+ one pad) = word 0x22A10100, little-endian
    values = np.array([0, 0, 5, 5, 0], np.uint16)
    assert encode_rvl(values) == bytes.fromhex("0001a122")
    np.testing.assert_array_equal(decode_rvl(bytes.fromhex("0001a122"), 5), values)
    # 1000 zeros: 1000 = 0o1750 -> nibbles 8 D F 1, then "0 non-zeros": word 0x8DF10000
    assert encode_rvl(np.zeros(1000, np.uint16)) == bytes.fromhex("0000f18d")
    np.testing.assert_array_equal(decode_rvl(bytes.fromhex("0000f18d"), 1000), np.zeros(1000))
    # a descending pair: 7 then 3, delta -4 -> zig-zag 7; zeros 0, nonzeros 2, 14 = E,1, 7
    values = np.array([7, 3], np.uint16)
    assert encode_rvl(values) == struct.pack("<I", 0x02E17000)
    np.testing.assert_array_equal(decode_rvl(encode_rvl(values), 2), values)
    assert encode_rvl(np.zeros(0, np.uint16)) == b""
    assert decode_rvl(b"", 0).size == 0


def test_rvl_matches_the_reference_codec() -> None:
    rng = np.random.default_rng(7)
    for trial in range(60):
        n = int(rng.integers(1, 400))
        kind = trial % 3
        if kind == 0:  # anything, with holes
            values = rng.integers(1, 65536, n).astype(np.uint16)
        elif kind == 1:  # small steps, like depth
            values = np.clip(3000 + np.cumsum(rng.integers(-9, 10, n)), 1, 65535).astype(np.uint16)
        else:  # long runs
            values = np.repeat(rng.integers(0, 3, n // 10 + 1) * 1234, 10)[:n].astype(np.uint16)
        values[rng.random(n) < rng.random()] = 0
        encoded = encode_rvl(values)
        assert encoded == reference_rvl_encode(values)
        np.testing.assert_array_equal(decode_rvl(encoded, n), values)
        assert reference_rvl_decode(encoded, n) == values.tolist()


def test_rvl_full_frame_round_trip() -> None:
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:120, 0:160]
    depth = (
        1500 + 300 * np.sin(xx / 20) + 200 * np.cos(yy / 15) + rng.normal(0, 2, xx.shape)
    ).astype(np.uint16)
    depth[rng.random(xx.shape) < 0.03] = 0
    depth[40:60, 30:90] = 0
    encoded = encode_rvl(depth)
    np.testing.assert_array_equal(decode_rvl(encoded, depth.size).reshape(depth.shape), depth)


def test_rvl_errors() -> None:
    good = encode_rvl(np.array([0, 0, 5, 5, 0], np.uint16))
    with pytest.raises(
        LogError, match=r"^corrupt RVL data: 3 bytes is not a whole number of 32-bit words$"
    ):
        decode_rvl(good[:3], 5)
    np.testing.assert_array_equal(decode_rvl(good, 4), [0, 0, 5, 5])  # words after are ignored
    with pytest.raises(
        LogError, match=r"^corrupt RVL data: runs overflow the 3 values of the image$"
    ):
        decode_rvl(good, 3)
    with pytest.raises(
        LogError, match=r"^corrupt RVL data: the words end with 5 of 10 values undecoded$"
    ):
        decode_rvl(good, 10)
    # zeros 0, nonzeros 1, zig-zag 1 = delta -1 from 0: a negative value
    with pytest.raises(LogError, match=r"^corrupt RVL data: a decoded value leaves 1\.\.65535$"):
        decode_rvl(struct.pack("<I", 0x01100000), 1)
    # zeros 0, nonzeros 9 (nibbles 9 1), then only two deltas and a cut-off code
    with pytest.raises(
        LogError, match=r"^corrupt RVL data: the words end inside a run of 9 values$"
    ):
        decode_rvl(struct.pack("<I", 0x091A1A1A), 9)
    with pytest.raises(
        LogError, match=r"^corrupt RVL data: a variable-length code longer than 10 nibbles$"
    ):
        decode_rvl(b"\xff" * 8 + b"\x00" * 4, 5)
    with pytest.raises(LogError, match=r"^RVL value count -1 is outside"):
        decode_rvl(good, -1)
    with pytest.raises(LogError, match=r"^RVL encodes uint16 values, got int64$"):
        encode_rvl(np.array([1, 2]))


def test_module_exports() -> None:
    for name in codecs.__all__:
        assert hasattr(codecs, name)
