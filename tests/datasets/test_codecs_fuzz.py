"""Fuzzing the image decoders: random, mutated and truncated messages and random header fields
raise only LogError (or decode to an image of the announced size)."""

from __future__ import annotations

import contextlib
import struct
from functools import cache

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vico.datasets.codecs import (
    COLOR_ENCODINGS,
    DEPTH_ENCODINGS,
    decode_color,
    decode_compressed_color,
    decode_compressed_depth,
    decode_depth,
    decode_rvl,
    encode_compressed_color,
    encode_compressed_depth,
)
from vico.datasets.errors import LogError

FUZZ = settings(
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

ENCODINGS = [*COLOR_ENCODINGS, *DEPTH_ENCODINGS, "yuv422", "bayer_rggb8", "", "RGB8", "16uc1"]

COLOR_FORMATS = [
    "jpeg",
    "png",
    "tiff",
    "rgb8; jpeg compressed bgr8",
    "rgb8; png compressed rgb8",
    "mono8; jpeg compressed ",
    "bgra8; png compressed bgra8",
    "16UC1; png compressed ",
    "16UC1; compressedDepth png",
    "h264",
    "",
    ";",
]
DEPTH_FORMATS = [
    "16UC1; compressedDepth png",
    "16UC1; compressedDepth rvl",
    "16UC1; compressedDepth",
    "16UC1",
    "32FC1; compressedDepth png",
    "32FC1; compressedDepth rvl",
    "mono16; compressedDepth png",
    "16UC1; png compressed ",
    "32FC1; tiff compressed ",
    "16UC1; compressedDepth zstd",
    "16UC1; jpeg compressed ",
    "rgb8; compressedDepth png",
    "compressedDepth",
    "",
]


@cache
def valid_messages() -> list[tuple[str, bytes]]:
    """One small valid message per compressed variant, to be mutated."""
    rng = np.random.default_rng(5)
    rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 8.0, (6, 8)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.3] = np.nan
    messages = [encode_compressed_color(rgb, "jpeg"), encode_compressed_color(rgb, "png")]
    messages += [
        encode_compressed_depth(depth, encoding, method)
        for encoding in ("16UC1", "32FC1")
        for method in ("png", "rvl")
    ]
    mm = np.where(np.isnan(depth), 0, depth * 1000).astype(np.uint16)
    ok, png16 = cv2.imencode(".png", mm)
    assert ok
    messages.append(("16UC1; png compressed ", png16.tobytes()))
    return messages


def check_depth(out: np.ndarray) -> None:
    assert out.dtype == np.float32
    assert out.ndim == 2
    valid = ~np.isnan(out)
    assert np.all(out[valid] > 0)
    assert np.all(np.isfinite(out[valid]))


def check_color(out: np.ndarray) -> None:
    assert out.dtype == np.uint8
    assert out.ndim == 3
    assert out.shape[2] == 3


def check_compressed(fmt: str, data: bytes) -> None:
    """Both compressed decoders either raise LogError or return a well-formed image."""
    with contextlib.suppress(LogError):
        check_color(decode_compressed_color(fmt, data))
    with contextlib.suppress(LogError):
        check_depth(decode_compressed_depth(fmt, data))


@FUZZ
@given(
    encoding=st.sampled_from(ENCODINGS),
    height=st.integers(-2, 9),
    width=st.integers(-2, 9),
    step=st.integers(-4, 40),
    data=st.binary(max_size=400),
    bigendian=st.booleans(),
)
def test_raw_decoders_raise_only_log_error(
    encoding: str, height: int, width: int, step: int, data: bytes, bigendian: bool
) -> None:
    try:
        rgb = decode_color(encoding, height, width, step, data, bigendian)
    except LogError:
        pass
    else:
        check_color(rgb)
        assert rgb.shape == (height, width, 3)
    try:
        depth = decode_depth(encoding, height, width, step, data, bigendian)
    except LogError:
        pass
    else:
        assert depth.shape == (height, width)
        check_depth(depth)


@FUZZ
@given(
    encoding=st.sampled_from([*COLOR_ENCODINGS, *DEPTH_ENCODINGS]),
    height=st.integers(1, 6),
    width=st.integers(1, 6),
    pad=st.integers(0, 5),
    seed=st.integers(0, 2**32 - 1),
    bigendian=st.booleans(),
)
def test_raw_decoders_accept_any_pixel_bytes(
    encoding: str, height: int, width: int, pad: int, seed: int, bigendian: bool
) -> None:
    """Correctly sized messages with arbitrary pixel bytes (NaN, inf, garbage) always decode."""
    layout = COLOR_ENCODINGS.get(encoding) or DEPTH_ENCODINGS[encoding]
    step = width * layout.channels * layout.itemsize + pad
    data = np.random.default_rng(seed).integers(0, 256, height * step, dtype=np.uint8).tobytes()
    if encoding in COLOR_ENCODINGS:
        assert decode_color(encoding, height, width, step, data, bigendian).shape == (
            height,
            width,
            3,
        )
    if encoding in DEPTH_ENCODINGS:
        depth = decode_depth(encoding, height, width, step, data, bigendian)
        assert depth.shape == (height, width)
        check_depth(depth)


def mutate(data: bytes, draw: st.DrawFn) -> bytes:
    """Flip, overwrite, insert or delete bytes, or truncate."""
    buf = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        action = draw(st.sampled_from(["flip", "set", "insert", "delete", "truncate"]))
        pos = draw(st.integers(0, max(len(buf) - 1, 0)))
        if action == "flip" and buf:
            buf[pos] ^= 1 << draw(st.integers(0, 7))
        elif action == "set" and buf:
            buf[pos] = draw(st.integers(0, 255))
        elif action == "insert":
            buf[pos:pos] = draw(st.binary(min_size=1, max_size=8))
        elif action == "delete" and buf:
            del buf[pos : pos + draw(st.integers(1, 8))]
        elif action == "truncate":
            del buf[pos:]
    return bytes(buf)


@st.composite
def mutated_messages(draw: st.DrawFn) -> tuple[str, bytes]:
    fmt, data = draw(st.sampled_from(valid_messages()))
    choice = draw(st.integers(0, 3))
    if choice == 0:  # random header fields in front of the real payload
        fmt_field = draw(st.sampled_from([0, 0, 1, -1, 2**31 - 1]))
        a = draw(st.floats(width=32, allow_nan=True, allow_infinity=True))
        b = draw(st.floats(width=32, allow_nan=True, allow_infinity=True))
        data = struct.pack("<iff", fmt_field, a, b) + data[12:]
    elif choice == 1:  # random RVL image size in front of the real words
        cols = draw(st.integers(0, 2**32 - 1))
        rows = draw(st.integers(0, 2**32 - 1))
        data = data[:12] + struct.pack("<II", cols, rows) + data[20:]
    else:
        data = mutate(data, draw)
    if draw(st.booleans()):
        fmt = draw(st.sampled_from(COLOR_FORMATS + DEPTH_FORMATS))
    return fmt, data


@FUZZ
@given(message=mutated_messages())
def test_compressed_decoders_raise_only_log_error(message: tuple[str, bytes]) -> None:
    check_compressed(*message)


@FUZZ
@given(
    fmt=st.one_of(st.sampled_from(COLOR_FORMATS + DEPTH_FORMATS), st.text(max_size=40)),
    data=st.binary(max_size=300),
)
def test_compressed_decoders_on_random_bytes(fmt: str, data: bytes) -> None:
    check_compressed(fmt, data)


@FUZZ
@given(data=st.binary(max_size=200), n=st.integers(-3, 3000))
def test_rvl_decoder_raises_only_log_error(data: bytes, n: int) -> None:
    try:
        out = decode_rvl(data, n)
    except LogError:
        return
    assert out.dtype == np.uint16
    assert out.shape == (n,)


@pytest.mark.parametrize("cut", range(0, 64, 3))
def test_every_truncation_of_the_valid_messages_is_handled(cut: int) -> None:
    for fmt, data in valid_messages():
        check_compressed(fmt, data[:cut])
