"""PNG / JPEG encoding for camera frames.

PNG at the default level 1 goes through the native core (`collab._core.encode_png`, the
png crate's fdeflate mode): ~19 us for a 64x64 MetaWorld frame here, against ~175 us for
OpenCV's level 1 at a ~10% smaller size, and the recorder encodes a frame every control
step. Other levels, and JPEG, use OpenCV when present, else Pillow.
"""

from __future__ import annotations

import struct

import numpy as np

_CV2 = None  # cv2 once looked up; False when it is not installed


def _opencv():
    """cv2 (opencv-python-headless comes with lerobot), imported on first use, or None."""
    global _CV2
    if _CV2 is None:
        try:
            import cv2
        except Exception:  # pragma: no cover - fallback path
            cv2 = False
        _CV2 = cv2
    return _CV2 or None

FORMATS = ("png", "jpeg")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
JPEG_MAGIC = b"\xff\xd8\xff"


def encode(image: np.ndarray, fmt: str = "png", *, png_compression: int = 1, jpeg_quality: int = 90) -> bytes:
    """Encode an HxWx3 uint8 RGB array as a whole PNG or JPEG file."""
    if fmt == "png":
        return encode_png(image, compression=png_compression)
    if fmt == "jpeg":
        return encode_jpeg(image, quality=jpeg_quality)
    raise ValueError(f"unknown image format {fmt!r} (expected one of {FORMATS})")


def _native_png():
    """`collab._core.encode_png`, imported on first use (importing `collab` stays light)."""
    global _NATIVE_PNG
    if _NATIVE_PNG is None:
        try:
            from collab._core import encode_png as native
        except ImportError:  # pragma: no cover - a source checkout without the built core
            native = False
        _NATIVE_PNG = native
    return _NATIVE_PNG


_NATIVE_PNG = None


def encode_png(image: np.ndarray, *, compression: int = 1) -> bytes:
    image = np.asarray(image)
    if compression == 1 and image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3:
        native = _native_png()
        if native:
            h, w, _ = image.shape
            return native(np.ascontiguousarray(image).tobytes(), w, h)
    _cv2 = _opencv()
    if _cv2 is not None:
        ok, buf = _cv2.imencode(
            ".png", np.ascontiguousarray(image[..., ::-1]), [_cv2.IMWRITE_PNG_COMPRESSION, int(compression)]
        )
        if not ok:  # pragma: no cover
            raise ValueError("cv2.imencode failed to encode PNG")
        return buf.tobytes()
    return _pil_encode(image, "PNG", compress_level=int(compression))


def encode_jpeg(image: np.ndarray, *, quality: int = 90) -> bytes:
    _cv2 = _opencv()
    if _cv2 is not None:
        ok, buf = _cv2.imencode(
            ".jpg", np.ascontiguousarray(image[..., ::-1]), [_cv2.IMWRITE_JPEG_QUALITY, int(quality)]
        )
        if not ok:  # pragma: no cover
            raise ValueError("cv2.imencode failed to encode JPEG")
        return buf.tobytes()
    return _pil_encode(image, "JPEG", quality=int(quality))


def _pil_encode(image: np.ndarray, fmt: str, **kw) -> bytes:
    import io

    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(np.asarray(image, dtype=np.uint8)).save(out, format=fmt, **kw)
    return out.getvalue()


def decode(data: bytes) -> np.ndarray:
    """Decode a PNG / JPEG file to an HxWx3 uint8 RGB array (raises ValueError if it does not decode)."""
    _cv2 = _opencv()
    if _cv2 is not None:
        arr = _cv2.imdecode(np.frombuffer(data, dtype=np.uint8), _cv2.IMREAD_COLOR)
        if arr is None:
            raise ValueError("image does not decode")
        return np.ascontiguousarray(arr[..., ::-1])
    import io

    from PIL import Image

    try:
        return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
    except Exception as e:
        raise ValueError(f"image does not decode: {e}") from e


def sniff_format(data: bytes) -> str | None:
    if data[:8] == PNG_MAGIC:
        return "png"
    if data[:3] == JPEG_MAGIC:
        return "jpeg"
    return None


def image_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) read from a PNG IHDR or a JPEG SOF header, without decoding; None if
    the bytes are neither."""
    fmt = sniff_format(data)
    if fmt == "png":
        if len(data) < 24 or data[12:16] != b"IHDR":
            return None
        w, h = struct.unpack(">II", data[16:24])
        return int(w), int(h)
    if fmt == "jpeg":
        i = 2
        n = len(data)
        while i + 4 <= n:
            if data[i] != 0xFF:
                return None
            marker = data[i + 1]
            if marker == 0xFF:  # fill byte
                i += 1
                continue
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                i += 2
                continue
            (length,) = struct.unpack(">H", data[i + 2 : i + 4])
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                if i + 9 > n:
                    return None
                h, w = struct.unpack(">HH", data[i + 5 : i + 9])
                return int(w), int(h)
            i += 2 + length
        return None
    return None


__all__ = ["FORMATS", "decode", "encode", "encode_jpeg", "encode_png", "image_size", "sniff_format"]
