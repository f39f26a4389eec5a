"""Frames as PNG for the browser: OpenCV's encoder when it is installed, else a small one built on zlib."""

from __future__ import annotations

import struct
import zlib

import numpy as np

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def as_image(frame: np.ndarray) -> np.ndarray:
    """A frame as a (H, W) or (H, W, 3) uint8 array: RGB(A) or grayscale renders, floats in [0, 1] or [0, 255].

    :raises ValueError: for an array that is not an image
    """
    image = np.asarray(frame)
    if image.ndim == 3 and image.shape[-1] == 1:
        image = image[..., 0]
    if image.ndim == 3 and image.shape[-1] == 4:
        image = image[..., :3]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[-1] != 3) or image.size == 0:
        raise ValueError(f"A frame must be (H, W), (H, W, 1), (H, W, 3) or (H, W, 4), got shape {image.shape}")
    if image.dtype != np.uint8:
        if np.issubdtype(image.dtype, np.floating) and image.size and float(np.nanmax(image)) <= 1.0:
            image = image * 255.0
        image = np.clip(np.nan_to_num(image), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(image)


def encode_png(frame: np.ndarray) -> bytes:
    """PNG bytes of an RGB or grayscale frame (see :func:`as_image` for what is accepted)."""
    image = as_image(frame)
    try:
        import cv2
    except ImportError:
        return _encode_png_zlib(image)
    bgr = image if image.ndim == 2 else image[..., ::-1]
    ok, data = cv2.imencode(".png", np.ascontiguousarray(bgr), [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:  # pragma: no cover - OpenCV refuses only images it cannot represent
        return _encode_png_zlib(image)
    return data.tobytes()


def _chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


def _encode_png_zlib(image: np.ndarray) -> bytes:
    """A PNG with filter 0 on every row: larger than OpenCV's, but needs nothing beyond the standard library."""
    height, width = image.shape[:2]
    color_type = 0 if image.ndim == 2 else 2
    rows = image.reshape(height, -1)
    raw = np.concatenate([np.zeros((height, 1), np.uint8), rows], axis=1).tobytes()
    header = struct.pack(">IIBBBBB", width, height, 8, color_type, 0, 0, 0)
    return PNG_SIGNATURE + _chunk(b"IHDR", header) + _chunk(b"IDAT", zlib.compress(raw, 6)) + _chunk(b"IEND", b"")
