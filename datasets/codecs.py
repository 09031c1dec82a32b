"""ROS image decoding into vico arrays (uint8 RGB colour, float32 metres depth with NaN where invalid):
raw Image, CompressedImage and compressedDepth (PNG or RVL after a 12-byte header), and the encoders.
"""

# Byte layouts follow image_transport_plugins (compressed_image_transport; compressed_depth_image_
# transport's codec.cpp, rvl_codec.cpp, compression_common.h), so messages recorded by ROS 1 and
# ROS 2 decode as ROS decodes them. Every problem with a message raises LogError with a one-line
# message; the log reader prefixes the file and topic.

from __future__ import annotations

import functools
import math
import struct
from types import ModuleType
from typing import Any, Literal, NamedTuple, TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import LogError

__all__ = [
    "COLOR_ENCODINGS",
    "DEPTH_ENCODINGS",
    "MAX_PIXELS",
    "Buffer",
    "CompressedDepthHeader",
    "decode_color",
    "decode_compressed_color",
    "decode_compressed_depth",
    "decode_depth",
    "decode_rvl",
    "encode_compressed_color",
    "encode_compressed_depth",
    "encode_depth_16uc1",
    "encode_rvl",
    "inverse_depth_parameters",
    "parse_compressed_depth_header",
]

#: What a message's ``data`` may be: ``bytes`` (mcap-ros2), a ``memoryview``, or a 1-D uint8
#: ``numpy`` array (rosbags).
Buffer: TypeAlias = bytes | bytearray | memoryview | NDArray[np.uint8]

#: Largest image (width x height) a compressed message may announce; a corrupt size field
#: beyond it is rejected before anything is allocated (8192 x 8192).
MAX_PIXELS = 1 << 26

U8 = NDArray[np.uint8]
U16 = NDArray[np.uint16]
F32 = NDArray[np.float32]

_INF32 = np.float32(np.inf)


class _Layout(NamedTuple):
    """How one raw encoding lays out a pixel: channel count, bytes per channel, numpy kind."""

    channels: int
    itemsize: int
    kind: Literal["u", "f"]
    to_rgb: str | None  # name of the cv2 colour conversion to RGB, None when already RGB


#: Raw colour encodings: ``mono16`` keeps the high byte (``>> 8``); ``8UC3`` is OpenCV's BGR.
COLOR_ENCODINGS: dict[str, _Layout] = {
    "rgb8": _Layout(3, 1, "u", None),
    "bgr8": _Layout(3, 1, "u", "COLOR_BGR2RGB"),
    "8UC3": _Layout(3, 1, "u", "COLOR_BGR2RGB"),
    "rgba8": _Layout(4, 1, "u", "COLOR_RGBA2RGB"),
    "bgra8": _Layout(4, 1, "u", "COLOR_BGRA2RGB"),
    "mono8": _Layout(1, 1, "u", "COLOR_GRAY2RGB"),
    "mono16": _Layout(1, 2, "u", "COLOR_GRAY2RGB"),
}

#: Raw depth encodings: integers in units of ``depth_scale_m`` (mm by default), or metres.
DEPTH_ENCODINGS: dict[str, _Layout] = {
    "16UC1": _Layout(1, 2, "u", None),
    "mono16": _Layout(1, 2, "u", None),
    "32FC1": _Layout(1, 4, "f", None),
}

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

#: ``compressed_depth_image_transport::ConfigHeader``: ``compressionFormat format`` (an enum,
#: 4 bytes), ``float depthParam[2]``; written in the recording machine's (little-endian) order.
_HEADER = struct.Struct("<iff")
_INV_DEPTH = 0  # compressionFormat::INV_DEPTH, the only value ROS writes
_RVL_SIZE = struct.Struct("<II")  # uint32 cols, uint32 rows before the RVL words

# ROS defaults of compressed_depth_image_transport (CompressedDepthPublisher.cfg).
_DEFAULT_DEPTH_MAX_M = 10.0
_DEFAULT_DEPTH_QUANTIZATION = 100.0


def _cv2() -> ModuleType:
    """OpenCV, imported on first use so that importing vico stays fast."""
    import cv2

    return cv2


# ----------------------------------------------------------------------------- buffers


def _bytes_of(data: Buffer) -> U8:
    """``data`` as a 1-D uint8 array without copying."""
    if isinstance(data, np.ndarray):
        if data.dtype == np.uint8 and data.ndim == 1:
            return np.ascontiguousarray(data)  # no copy unless strided
        if data.dtype.hasobject or not data.flags.c_contiguous:
            msg = f"image data is a {data.dtype} array of shape {data.shape}, expected bytes"
            raise LogError(msg)
        return data.reshape(-1).view(np.uint8)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except (TypeError, ValueError, BufferError) as exc:
        msg = f"image data is not a byte buffer ({type(data).__name__}: {exc})"
        raise LogError(msg) from None


def _check_size(width: int, height: int, what: str) -> None:
    if width <= 0 or height <= 0:
        msg = f"{what} size {width}x{height} is empty"
        raise LogError(msg)
    if width * height > MAX_PIXELS:
        msg = f"{what} size {width}x{height} exceeds the limit of {MAX_PIXELS} pixels"
        raise LogError(msg)


def _raw_view(
    encoding: str,
    layout: _Layout,
    height: int,
    width: int,
    step: int,
    data: Buffer,
    is_bigendian: bool,
) -> NDArray[Any]:
    """A strided view ``(H, W)`` or ``(H, W, C)`` of a raw image message, checked against its size."""
    height, width, step = int(height), int(width), int(step)
    if width <= 0 or height <= 0:
        msg = f"image size {width}x{height} is empty"
        raise LogError(msg)
    pixel = layout.channels * layout.itemsize
    row = width * pixel
    if step < row:
        msg = (
            f"image step {step} is shorter than one row of {width} {encoding} pixels ({row} bytes)"
        )
        raise LogError(msg)
    buf = _bytes_of(data)
    need = height * step
    if buf.size != need:
        msg = f"image data has {buf.size} bytes, expected height {height} x step {step} = {need}"
        raise LogError(msg)
    order = ">" if is_bigendian and layout.itemsize > 1 else "<"
    dtype = np.dtype(f"{order}{layout.kind}{layout.itemsize}")
    if layout.channels == 1:
        shape: tuple[int, ...] = (height, width)
        strides: tuple[int, ...] = (step, layout.itemsize)
    else:
        shape = (height, width, layout.channels)
        strides = (step, pixel, layout.itemsize)
    return np.ndarray(shape, dtype=dtype, buffer=buf, strides=strides)


# ----------------------------------------------------------------------------- raw images


def decode_color(
    encoding: str,
    height: int,
    width: int,
    step: int,
    data: Buffer,
    is_bigendian: bool = False,
) -> U8:
    """Colour image ``uint8 (H, W, 3)`` RGB from the fields of a ``sensor_msgs/Image``.

    Encodings: ``rgb8 bgr8 rgba8 bgra8 mono8 mono16 8UC3`` (``mono*`` is replicated to the three
    channels, ``mono16`` keeps its high byte, ``8UC3`` is BGR). ``step`` is the row length in
    bytes (row padding is skipped); ``is_bigendian`` applies to ``mono16``. ``rgb8`` without row
    padding returns a read-only view of ``data`` (no copy); every other case a new array.
    """
    layout = COLOR_ENCODINGS.get(encoding)
    if layout is None:
        if encoding in DEPTH_ENCODINGS:
            msg = f"image encoding {encoding!r} is depth, not colour (colour encodings: {', '.join(COLOR_ENCODINGS)})"
        else:
            msg = f"unknown image encoding {encoding!r} (colour encodings: {', '.join(COLOR_ENCODINGS)})"
        raise LogError(msg)
    view = _raw_view(encoding, layout, height, width, step, data, is_bigendian)
    if layout.to_rgb is None:
        if view.flags.c_contiguous:
            view.flags.writeable = False
            return view
        return np.ascontiguousarray(view)
    if layout.itemsize == 2:  # mono16: the high byte of each sample
        view = (view >> 8).astype(np.uint8)
    cv2 = _cv2()
    return cv2.cvtColor(view, getattr(cv2, layout.to_rgb))


def _metres_from_units(units: NDArray[np.unsignedinteger], depth_scale_m: float) -> F32:
    """``float32(units) * float32(depth_scale_m)`` [m], NaN where ``units == 0``.

    Branch-free, so its speed does not depend on how many pixels are invalid: the product, then
    a division by the 0/1 mask of valid pixels (x / 1 = x exactly, 0 / 0 = NaN). A 65536-entry
    lookup table and ``astype`` + multiply + masked NaN assignment were slower (see the report).
    """
    out = np.multiply(units, np.float32(depth_scale_m), dtype=np.float32)
    with np.errstate(invalid="ignore"):
        np.divide(out, (units != 0).view(np.uint8), out=out)
    return out


def _check_scale(depth_scale_m: float) -> float:
    scale = float(depth_scale_m)
    if not (math.isfinite(scale) and scale > 0.0):
        msg = f"depth scale must be a positive number of metres per unit, got {depth_scale_m!r}"
        raise LogError(msg)
    return scale


def _metres_from_float(depth: NDArray[np.floating]) -> F32:
    """float32 metres with NaN where ``depth`` is 0, negative or non-finite.

    Branch-free like :func:`_metres_from_units`: ``0 / valid`` is 0 or NaN, added to the depth
    (``np.where`` and masked assignment slow down with the number of invalid pixels).
    """
    valid = depth > 0
    valid &= depth < _INF32
    with np.errstate(invalid="ignore"):  # 0 / 0, and signalling NaNs in the input
        out = np.divide(np.float32(0.0), valid.view(np.uint8), dtype=np.float32)
        out += depth
    return out


def decode_depth(
    encoding: str,
    height: int,
    width: int,
    step: int,
    data: Buffer,
    is_bigendian: bool = False,
    *,
    depth_scale_m: float = 0.001,
) -> F32:
    """Depth image ``float32 (H, W)`` [m] from the fields of a ``sensor_msgs/Image``.

    ``16UC1`` and ``mono16`` hold integers in units of ``depth_scale_m`` metres (mm by default;
    TUM RGB-D PNGs use 1/5000 m), converted in float32 (``float32(units) * float32(scale)``,
    within one float32 ulp of the exact product); ``32FC1`` holds metres. Stored zeros, negative and non-finite
    values become NaN. ``step`` (row padding) and ``is_bigendian`` are honoured.
    """
    layout = DEPTH_ENCODINGS.get(encoding)
    if layout is None:
        if encoding in COLOR_ENCODINGS:
            msg = f"image encoding {encoding!r} is colour, not depth (depth encodings: {', '.join(DEPTH_ENCODINGS)})"
        else:
            msg = f"unknown image encoding {encoding!r} (depth encodings: {', '.join(DEPTH_ENCODINGS)})"
        raise LogError(msg)
    scale = _check_scale(depth_scale_m)
    view = _raw_view(encoding, layout, height, width, step, data, is_bigendian)
    if layout.kind == "u":
        return _metres_from_units(view, scale)
    return _metres_from_float(view)


def encode_depth_16uc1(depth_m: ArrayLike, *, depth_scale_m: float = 0.001) -> U16:
    """``16UC1`` image from depth [m]: units of ``depth_scale_m`` (mm by default), rounded.

    NaN, zero, negative and infinite depths become 0 (invalid); valid depths are clipped to
    ``1 .. 65535`` units (65.535 m in mm).
    """
    scale = _check_scale(depth_scale_m)
    d = np.asarray(depth_m, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        valid = np.isfinite(d) & (d > 0)
        units = np.clip(np.rint(np.where(valid, d, 0.0) / scale), 1, 65535)
    return np.where(valid, units, 0).astype(np.uint16)


# ----------------------------------------------------------------------------- format strings


def _split_format(format: str) -> tuple[str, str | None]:
    """``"rgb8; jpeg compressed bgr8"`` -> ``("rgb8", "; jpeg compressed bgr8")``; no ``;`` -> rest None."""
    pos = format.find(";")
    if pos < 0:
        return format.strip(), None
    return format[:pos].strip(), format[pos:]


def _image_magic(buf: U8) -> str | None:
    head = buf[:8].tobytes()
    if head.startswith(_PNG_SIGNATURE):
        return "png"
    if head.startswith(b"\xff\xd8\xff"):
        return "jpeg"
    if head.startswith((b"II*\x00", b"MM\x00*")):
        return "tiff"
    return None


def _png_size(buf: U8) -> tuple[int, int] | None:
    """Width and height from a PNG's IHDR chunk, or None when the header is cut short."""
    if buf.size < 24 or buf[12:16].tobytes() != b"IHDR":
        return None
    width, height = struct.unpack(">II", buf[16:24].tobytes())
    return int(width), int(height)


#: JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic), which carry the size.
_JPEG_SOF = frozenset(
    (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF)
)


def _jpeg_size(buf: U8) -> tuple[int, int] | None:
    """Width and height from a JPEG's start-of-frame segment, or None when it is not found."""
    data = buf.data
    i, n = 2, buf.size
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # markers without a length
            i += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image or start of scan before any frame header
            return None
        if marker in _JPEG_SOF:
            if i + 9 > n:
                return None
            height = (data[i + 5] << 8) | data[i + 6]
            width = (data[i + 7] << 8) | data[i + 8]
            return width, height
        i += 2 + ((data[i + 2] << 8) | data[i + 3])
    return None


def _imdecode(buf: U8, flags: int, what: str) -> NDArray[Any]:
    """``cv2.imdecode`` whose failures (None, cv2.error) become :class:`LogError`."""
    if buf.size == 0:
        msg = f"{what} data is empty"
        raise LogError(msg)
    magic = _image_magic(buf)
    if magic is None:
        msg = (
            f"{what} data is not a JPEG, PNG or TIFF image (starts with {buf[:8].tobytes().hex()})"
        )
        raise LogError(msg)
    if magic == "png":
        size = _png_size(buf)
        if size is None:
            msg = f"corrupt {what} data: PNG header cut short ({buf.size} bytes)"
            raise LogError(msg)
        _check_size(*size, what=what)
    elif magic == "jpeg":
        size = _jpeg_size(buf)
        if size is not None:  # a corrupt size must not make OpenCV allocate gigabytes
            _check_size(*size, what=what)
    cv2 = _cv2()
    try:
        image = cv2.imdecode(buf, flags)
    except cv2.error as exc:
        lines = [line for line in str(exc).splitlines() if line.strip()]
        msg = f"corrupt {what} data: OpenCV failed ({lines[-1].strip() if lines else 'no message'})"
        raise LogError(msg) from None
    if image is None:
        msg = f"corrupt {what} data: OpenCV cannot decode this {magic.upper()} ({buf.size} bytes)"
        raise LogError(msg)
    return image


def _check_shape(image: NDArray[Any], expected_shape: tuple[int, int] | None, what: str) -> None:
    if expected_shape is not None and image.shape[:2] != tuple(expected_shape):
        h, w = image.shape[:2]
        eh, ew = expected_shape
        msg = f"{what} is {w}x{h}, expected {ew}x{eh}"
        raise LogError(msg)


# ----------------------------------------------------------------------------- CompressedImage


_COMPRESSED_METHODS = ("jpeg", "jpg", "png", "tiff")


def _compressed_method(format: str, rest: str | None, encoding: str) -> str:
    """The compression named by a ``compressed_image_transport`` format string."""
    words = (rest if rest is not None else encoding).replace(";", " ").split()
    for word in words:
        if word.lower() in _COMPRESSED_METHODS:
            return "jpeg" if word.lower() == "jpg" else word.lower()
    msg = f"unknown compressed image format {format!r} (expected jpeg, png or tiff)"
    raise LogError(msg)


def decode_compressed_color(
    format: str, data: Buffer, *, expected_shape: tuple[int, int] | None = None
) -> U8:
    """Colour image ``uint8 (H, W, 3)`` RGB from a ``sensor_msgs/CompressedImage``.

    ``format`` is what ``compressed_image_transport`` writes: ``"jpeg"``, ``"png"`` (older
    versions) or ``"<encoding>; <jpeg|png|tiff> compressed <target>"``. As in ROS, the decoded
    channels are BGR unless the format names a colour source encoding without ``compressed
    bgr`` (then they are RGB). Grey images are replicated, 16-bit ones keep the high byte.
    ``expected_shape`` ``(H, W)``, when given, is checked.
    """
    if "compressedDepth" in format:
        msg = f"compressed image format {format!r} is compressedDepth (depth), not colour"
        raise LogError(msg)
    encoding, rest = _split_format(format)
    method = _compressed_method(format, rest, encoding)
    if rest is not None and encoding in ("16UC1", "32FC1"):
        msg = f"compressed image format {format!r} holds depth ({encoding}), not colour"
        raise LogError(msg)
    # compressed_subscriber.cpp: with a colour source encoding and no "compressed bgr", the
    # compressed channels are in RGB order; otherwise (older formats, bgr targets) BGR.
    channels_are_rgb = (
        rest is not None and _is_color_encoding(encoding) and "compressed bgr" not in rest
    )
    cv2 = _cv2()
    what = f"compressed {method} image"
    # IMREAD_COLOR (OpenCV's BGR labelling, grey replicated, 16 bit -> 8 bit); EXIF orientation
    # is ignored as ROS's IMREAD_UNCHANGED does. OpenCV >= 4.11 can swap to RGB while decoding.
    flags = cv2.IMREAD_IGNORE_ORIENTATION | cv2.IMREAD_COLOR
    rgb_flag = getattr(cv2, "IMREAD_COLOR_RGB", None)
    if channels_are_rgb:
        image = _imdecode(_bytes_of(data), flags, what)
    elif rgb_flag is not None:
        image = _imdecode(_bytes_of(data), cv2.IMREAD_IGNORE_ORIENTATION | rgb_flag, what)
    else:
        image = cv2.cvtColor(_imdecode(_bytes_of(data), flags, what), cv2.COLOR_BGR2RGB)
    _check_shape(image, expected_shape, "compressed image")
    return image


def _is_color_encoding(encoding: str) -> bool:
    """``sensor_msgs::image_encodings::isColor``: rgb/bgr with or without alpha, 8 or 16 bit."""
    return encoding in ("rgb8", "bgr8", "rgba8", "bgra8", "rgb16", "bgr16", "rgba16", "bgra16")


def encode_compressed_color(
    rgb: ArrayLike,
    method: Literal["jpeg", "png"] = "jpeg",
    quality: int = 95,
    *,
    png_level: int = 3,
) -> tuple[str, bytes]:
    """``(format, data)`` of a ``CompressedImage`` as ``compressed_image_transport`` publishes an
    ``rgb8`` image: ``"rgb8; jpeg compressed bgr8"`` (JPEG ``quality`` 1..100) or
    ``"rgb8; png compressed bgr8"`` (zlib ``png_level`` 0..9)."""
    image = np.asarray(rgb)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        msg = f"colour image must be uint8 (H, W, 3), got {image.dtype} {image.shape}"
        raise LogError(msg)
    cv2 = _cv2()
    bgr = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR)
    if method == "jpeg":
        if not 1 <= int(quality) <= 100:
            msg = f"JPEG quality must be 1..100, got {quality}"
            raise LogError(msg)
        ok, out = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    elif method == "png":
        ok, out = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, _png_level(png_level)])
    else:
        msg = f"unknown compression method {method!r} (expected jpeg or png)"
        raise LogError(msg)
    if not ok:
        msg = f"OpenCV could not encode a {image.shape[1]}x{image.shape[0]} {method} image"
        raise LogError(msg)
    return f"rgb8; {method} compressed bgr8", out.tobytes()


def _png_level(level: int) -> int:
    if not 0 <= int(level) <= 9:
        msg = f"PNG compression level must be 0..9, got {level}"
        raise LogError(msg)
    return int(level)


# ----------------------------------------------------------------------------- compressedDepth


class CompressedDepthHeader(NamedTuple):
    """``compressed_depth_image_transport::ConfigHeader``: format and inverse-depth parameters."""

    format: int  # compressionFormat; 0 = INV_DEPTH
    depth_quant_a: float  # depthQuantA [m * quantization units]
    depth_quant_b: float  # depthQuantB [quantization units]


def parse_compressed_depth_header(data: Buffer) -> CompressedDepthHeader:
    """The 12-byte ``ConfigHeader`` at the front of a ``compressedDepth`` message."""
    buf = _bytes_of(data)
    if buf.size <= _HEADER.size:
        msg = f"compressedDepth data is {buf.size} bytes, no payload after its {_HEADER.size}-byte header"
        raise LogError(msg)
    fmt, a, b = _HEADER.unpack(buf[: _HEADER.size].tobytes())
    if fmt != _INV_DEPTH:
        msg = f"compressedDepth header names unknown compression format {fmt} (expected {_INV_DEPTH}, INV_DEPTH)"
        raise LogError(msg)
    return CompressedDepthHeader(int(fmt), float(a), float(b))


def inverse_depth_parameters(
    depth_max_m: float = _DEFAULT_DEPTH_MAX_M,
    depth_quantization: float = _DEFAULT_DEPTH_QUANTIZATION,
) -> tuple[float, float]:
    """``(depthQuantA, depthQuantB)`` in float32 as ``encodeCompressedDepthImage`` computes them:
    ``A = z0 (z0 + 1)``, ``B = 1 - A / depth_max`` with ``z0 = depth_quantization``."""
    if not (math.isfinite(depth_max_m) and depth_max_m > 0):
        msg = f"depth_max_m must be a positive number of metres, got {depth_max_m!r}"
        raise LogError(msg)
    if not (math.isfinite(depth_quantization) and depth_quantization > 0):
        msg = f"depth_quantization must be positive, got {depth_quantization!r}"
        raise LogError(msg)
    z0 = np.float32(depth_quantization)
    a = np.float32(z0 * (z0 + np.float32(1.0)))
    b = np.float32(np.float32(1.0) - a / np.float32(depth_max_m))
    return float(a), float(b)


@functools.lru_cache(maxsize=8)
def _inverse_depth_lut(a: float, b: float) -> F32:
    """uint16 quantized inverse depth -> float32 metres, ``A / (q - B)`` in float32 as ROS does;
    q = 0 and results that are not positive finite depths are NaN."""
    q = np.arange(65536, dtype=np.float32)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        lut = np.float32(a) / (q - np.float32(b))
    lut[0] = np.nan
    lut = _metres_from_float(lut)
    lut.flags.writeable = False
    return lut


def _parse_compressed_depth_format(format: str) -> tuple[str, str, bool]:
    """``(encoding, method, has_header)`` from a CompressedImage format carrying depth."""
    encoding, rest = _split_format(format)
    if encoding not in DEPTH_ENCODINGS:
        msg = f"compressed depth format {format!r} names {encoding!r}, not a depth encoding ({', '.join(DEPTH_ENCODINGS)})"
        raise LogError(msg)
    if rest is None:  # the oldest compressedDepth publishers wrote only the encoding
        return encoding, "png", True
    if "compressedDepth" in rest:  # decodeCompressedDepthImage's rules, in its order
        if "compressedDepth png" in rest:
            return encoding, "png", True
        if "compressedDepth rvl" in rest:
            return encoding, "rvl", True
        if "compressedDepth " not in rest:
            return encoding, "png", True
        msg = f"unknown compressedDepth format {format!r} (expected png or rvl)"
        raise LogError(msg)
    method = _compressed_method(format, rest, encoding)  # compressed_image_transport, no header
    if method == "jpeg":
        msg = f"compressed depth format {format!r}: JPEG cannot hold depth"
        raise LogError(msg)
    return encoding, method, False


def decode_compressed_depth(
    format: str,
    data: Buffer,
    *,
    depth_scale_m: float = 0.001,
    expected_shape: tuple[int, int] | None = None,
) -> F32:
    """Depth image ``float32 (H, W)`` [m], NaN where invalid, from a ``CompressedImage``.

    ``compressedDepth`` formats (``"16UC1; compressedDepth png"``, ``"16UC1; compressedDepth"``,
    ``"32FC1; compressedDepth rvl"``, ...): a 12-byte ``ConfigHeader`` then a 16-bit PNG or an RVL
    payload (uint32 cols, uint32 rows, RVL words). ``16UC1``/``mono16`` payloads are integers in
    units of ``depth_scale_m`` (mm); ``32FC1`` payloads are quantized inverse depth, decoded as
    ``depthQuantA / (q - depthQuantB)`` with the header's parameters (q = 0 is invalid).
    Also the header-less ``compressed_image_transport`` depth formats ``"16UC1; png compressed "``
    (16-bit PNG or TIFF) and ``"32FC1; tiff compressed "`` (float TIFF in metres).
    ``expected_shape`` ``(H, W)``, when given, is checked.
    """
    scale = _check_scale(depth_scale_m)
    encoding, method, has_header = _parse_compressed_depth_format(format)
    buf = _bytes_of(data)
    if not has_header:
        image = _imdecode(buf, _cv2().IMREAD_UNCHANGED, f"compressed {method} depth")
        _check_shape(image, expected_shape, "compressed depth image")
        if image.ndim == 2 and image.dtype == np.uint16:
            return _metres_from_units(image, scale)
        if image.ndim == 2 and image.dtype == np.float32:
            return _metres_from_float(image)
        msg = f"compressed depth image is {_describe(image)}, expected 16-bit or float32 single-channel"
        raise LogError(msg)
    header = parse_compressed_depth_header(buf)
    payload = buf[_HEADER.size :]
    if method == "png":
        if not payload[:8].tobytes().startswith(_PNG_SIGNATURE):
            msg = f"compressedDepth png payload is not a PNG image (starts with {payload[:8].tobytes().hex()})"
            raise LogError(msg)
        image = _imdecode(payload, _cv2().IMREAD_UNCHANGED, "compressedDepth PNG")
        if image.ndim != 2 or image.dtype != np.uint16:
            msg = f"compressedDepth PNG is {_describe(image)}, expected 16-bit single-channel"
            raise LogError(msg)
        quantized: U16 = image
    else:
        quantized = _decode_rvl_image(payload)
    _check_shape(quantized, expected_shape, "compressedDepth image")
    if encoding == "32FC1":
        a, b = header.depth_quant_a, header.depth_quant_b
        if not (math.isfinite(a) and math.isfinite(b) and a != 0.0):
            msg = f"compressedDepth header has unusable inverse-depth parameters depthQuantA={a}, depthQuantB={b}"
            raise LogError(msg)
        return _inverse_depth_lut(a, b).take(quantized)
    return _metres_from_units(quantized, scale)


def _describe(image: NDArray[Any]) -> str:
    channels = 1 if image.ndim == 2 else image.shape[2]
    return f"{image.dtype.itemsize * 8}-bit {channels}-channel"


def _decode_rvl_image(payload: U8) -> U16:
    """uint32 cols, uint32 rows, then RVL words -> uint16 (rows, cols)."""
    if payload.size < _RVL_SIZE.size:
        msg = f"compressedDepth rvl payload is {payload.size} bytes, shorter than its 8-byte size header"
        raise LogError(msg)
    cols, rows = _RVL_SIZE.unpack(payload[: _RVL_SIZE.size].tobytes())
    _check_size(cols, rows, "RVL image")
    return decode_rvl(payload[_RVL_SIZE.size :], rows * cols).reshape(rows, cols)


def encode_compressed_depth(
    depth_m: ArrayLike,
    encoding: Literal["16UC1", "32FC1"] = "16UC1",
    method: Literal["png", "rvl"] = "png",
    *,
    depth_max_m: float = _DEFAULT_DEPTH_MAX_M,
    depth_quantization: float = _DEFAULT_DEPTH_QUANTIZATION,
    png_level: int = 3,
) -> tuple[str, bytes]:
    """``(format, data)`` of a ``compressedDepth`` message as ``encodeCompressedDepthImage`` builds it.

    ``16UC1``: depth in mm (:func:`encode_depth_16uc1`), values above ``depth_max_m`` set to 0.
    ``32FC1``: quantized inverse depth ``q = trunc(A / d + B)`` with ``A, B`` from
    :func:`inverse_depth_parameters`; depths at or beyond ``depth_max_m``, invalid depths, and
    depths too close to fit 16 bits (``q > 65535``, below about 0.15 m with the defaults)
    become 0. The ``ConfigHeader`` (INV_DEPTH, A, B) precedes the PNG or RVL payload.
    """
    depth = np.asarray(depth_m, dtype=np.float32)
    if depth.ndim != 2 or depth.size == 0:
        msg = f"depth image must be a non-empty (H, W) array, got shape {depth.shape}"
        raise LogError(msg)
    a, b = inverse_depth_parameters(depth_max_m, depth_quantization)
    if encoding == "32FC1":
        a32, b32 = np.float32(a), np.float32(b)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            q = a32 / depth + b32
            keep = (depth > 0) & (depth < np.float32(depth_max_m)) & (q < 65536.0)
        quantized = np.where(keep, q, 0).astype(np.uint16)
    elif encoding == "16UC1":
        quantized = encode_depth_16uc1(depth)
        # the 16-bit branch: static_cast<unsigned short>(depth_max * 1000.0f), larger -> 0
        quantized[quantized > min(int(depth_max_m * 1000.0), 65535)] = 0
    else:
        msg = f"compressedDepth encoding must be 16UC1 or 32FC1, got {encoding!r}"
        raise LogError(msg)
    if method == "png":
        ok, out = _cv2().imencode(
            ".png", quantized, [_cv2().IMWRITE_PNG_COMPRESSION, _png_level(png_level)]
        )
        if not ok:
            msg = f"OpenCV could not encode a {depth.shape[1]}x{depth.shape[0]} 16-bit PNG"
            raise LogError(msg)
        payload = out.tobytes()
    elif method == "rvl":
        rows, cols = quantized.shape
        payload = _RVL_SIZE.pack(cols, rows) + encode_rvl(quantized)
    else:
        msg = f"unknown compressedDepth method {method!r} (expected png or rvl)"
        raise LogError(msg)
    # ROS 1 left depthParam uninitialised for 16UC1, newer versions zero it; vico writes A, B for
    # 32FC1 and zeros otherwise.
    params = (a, b) if encoding == "32FC1" else (0.0, 0.0)
    header = _HEADER.pack(_INV_DEPTH, *params)
    return f"{encoding}; compressedDepth {method}", header + payload


# ----------------------------------------------------------------------------- RVL

# RVL (Wilson, "Fast Lossless Depth Image Compression", 2017) as rvl_codec.cpp implements it:
# pixels go in runs "number of zeros, number of non-zeros, zig-zag deltas of the non-zeros"
# (the previous value carries across zero runs); each number is a variable-length code of
# 3-bit groups, least significant first, in 4-bit nibbles whose high bit says "more follows";
# nibbles fill 32-bit words from the most significant end, words stored little-endian, the
# last word padded with zero nibbles.

_MAX_VLE_NIBBLES = 10  # longest code accepted: 30 bits; ROS writes 9 nibbles for 2**26 values


def _nibbles_of(words: U8) -> U8:
    """The nibble stream of little-endian 32-bit words, most significant nibble first."""
    msb_first = words.reshape(-1, 4)[:, ::-1].reshape(-1)
    nibbles = np.empty(msb_first.size * 2, dtype=np.uint8)
    nibbles[0::2] = msb_first >> 4
    nibbles[1::2] = msb_first & 0x0F
    return nibbles


def _vle_decode(nibbles: U8) -> NDArray[np.int32]:
    """All complete variable-length codes of a nibble stream (a cut-off last code is dropped).

    A segmented suffix scan by doubling: after the step with window ``m``, ``acc[i]`` holds the
    groups ``i .. i+2m-1`` of its code (least significant first) and ``more[i]`` says the code
    goes on past them; four steps cover the longest accepted code. The value of each code is
    then ``acc`` at its first nibble. Elementwise passes only, no per-code gathers.
    """
    terminal = nibbles < 8  # a nibble without the continuation bit ends its code
    last = nibbles.size - 1 - int(np.argmax(terminal[::-1])) if nibbles.size else -1
    if last < 0 or not terminal[last]:
        return np.zeros(0, dtype=np.int32)
    terminal = terminal[: last + 1]
    more = ~terminal
    # codes of more than 10 nibbles (10 continuation nibbles in a row) would overflow 30 bits
    c2 = more[:-1] & more[1:]
    c4 = c2[:-2] & c2[2:]
    c8 = c4[:-4] & c4[4:]
    if c8.size > 2 and (c8[:-2] & c2[8:]).any():
        msg = f"corrupt RVL data: a variable-length code longer than {_MAX_VLE_NIBBLES} nibbles"
        raise LogError(msg)
    acc = (nibbles[: last + 1] & 7).astype(np.int32)
    shifted = np.empty_like(acc)
    m = 1
    while m < more.size and more[:-m].any():
        go_on = more[:-m]
        part = shifted[:-m]
        np.left_shift(acc[m:], 3 * m, out=part)
        part *= go_on
        acc[:-m] += part
        more[:-m] = go_on & more[m:]
        more[-m:] = False
        m *= 2
    first = np.flatnonzero(terminal[:-1]) + 1
    return np.concatenate((acc[:1], acc.take(first)))


def decode_rvl(data: Buffer, n_values: int) -> U16:
    """``n_values`` uint16 values from RVL words (``RvlCodec::DecompressRVL``), checked.

    Raises :class:`LogError` when the words run out, a run overflows ``n_values``, a code is
    too long, a decoded value leaves ``1..65535`` or the byte count is not a whole number of
    words. Words after the last needed one are ignored, as in ROS.
    """
    n = int(n_values)
    if n < 0 or n > MAX_PIXELS:
        msg = f"RVL value count {n} is outside 0..{MAX_PIXELS}"
        raise LogError(msg)
    if n == 0:
        return np.zeros(0, dtype=np.uint16)
    buf = _bytes_of(data)
    if buf.size % 4:
        msg = f"corrupt RVL data: {buf.size} bytes is not a whole number of 32-bit words"
        raise LogError(msg)
    values = _vle_decode(_nibbles_of(buf))
    # Walk the runs (zeros, nonzeros, nonzeros x zig-zag delta), visiting only run headers.
    m = values.size
    starts: list[int] = []
    remaining = n
    p = 0
    item = values.item
    while remaining > 0:
        if p + 1 >= m:
            msg = f"corrupt RVL data: the words end with {remaining} of {n} values undecoded"
            raise LogError(msg)
        zeros, nonzeros = item(p), item(p + 1)
        remaining -= zeros + nonzeros
        if remaining < 0:
            msg = f"corrupt RVL data: runs overflow the {n} values of the image"
            raise LogError(msg)
        starts.append(p)
        p += 2 + nonzeros
    if p > m:
        msg = f"corrupt RVL data: the words end inside a run of {item(starts[-1] + 1)} values"
        raise LogError(msg)
    headers = np.asarray(starts, dtype=np.int64)
    zeros_r = values.take(headers).astype(np.int64)
    nonzeros_r = values.take(headers + 1).astype(np.int64)
    before = np.cumsum(nonzeros_r) - nonzeros_r  # non-zero values of the runs before each run
    pixel_start = np.cumsum(zeros_r) + before  # first pixel of each run's non-zero block
    total = int(before[-1] + nonzeros_r[-1])
    ordinal = np.arange(total, dtype=np.int64)
    zigzag = values.take(np.repeat(headers + 2 - before, nonzeros_r) + ordinal)
    delta = zigzag >> 1
    delta ^= -(zigzag & 1)
    # The previous value carries across zero runs. int32 cannot wrap unnoticed: deltas are below
    # 2**29, so a partial sum beyond 2**31 needs one beyond 65535 first, which the check catches.
    current = np.cumsum(delta, out=delta)
    if total and (int(current.min()) < 1 or int(current.max()) > 65535):
        msg = "corrupt RVL data: a decoded value leaves 1..65535"
        raise LogError(msg)
    out = np.zeros(n, dtype=np.uint16)
    out[np.repeat(pixel_start - before, nonzeros_r) + ordinal] = current
    return out


def encode_rvl(values: ArrayLike) -> bytes:
    """RVL words of uint16 values in row-major order (``RvlCodec::CompressRVL``), byte-exact."""
    x = np.asarray(values)
    if x.dtype != np.uint16:
        msg = f"RVL encodes uint16 values, got {x.dtype}"
        raise LogError(msg)
    x = x.reshape(-1)
    if x.size == 0:
        return b""
    nonzero = x != 0
    edges = np.flatnonzero(nonzero[1:] != nonzero[:-1]) + 1
    runs = np.diff(np.concatenate(([0], edges, [x.size])))
    if nonzero[0]:
        runs = np.concatenate(([0], runs))  # every pair starts with a (possibly empty) zero run
    if runs.size % 2:
        runs = np.concatenate((runs, [0]))  # trailing zeros are followed by "0 non-zeros"
    zeros, nonzeros = runs[0::2], runs[1::2]
    current = x[nonzero].astype(np.int64)
    delta = np.diff(current, prepend=0)
    zigzag = np.where(delta >= 0, delta << 1, ((-delta) << 1) - 1)
    n_pairs = zeros.size
    headers = 2 * np.arange(n_pairs) + np.concatenate(([0], np.cumsum(nonzeros)[:-1]))
    sequence = np.empty(2 * n_pairs + zigzag.size, dtype=np.int64)
    is_delta = np.ones(sequence.size, dtype=bool)
    is_delta[headers] = False
    is_delta[headers + 1] = False
    sequence[headers] = zeros
    sequence[headers + 1] = nonzeros
    sequence[is_delta] = zigzag
    # nibbles per code: 1 + number of further 3-bit groups
    counts = np.ones(sequence.size, dtype=np.int64)
    rest = sequence >> 3
    while rest.any():
        counts += rest > 0
        rest >>= 3
    first = np.cumsum(counts) - counts
    total = int(counts.sum())
    nibbles = np.zeros(-(-total // 8) * 8, dtype=np.uint8)  # zero padding of the last word
    for k in range(int(counts.max())):
        sel = np.flatnonzero(counts > k)
        group = (sequence[sel] >> (3 * k)) & 7
        more = (counts[sel] > k + 1).astype(np.int64) << 3
        nibbles[first[sel] + k] = group | more
    packed = (nibbles[0::2] << 4) | nibbles[1::2]
    return packed.reshape(-1, 4)[:, ::-1].tobytes()
