"""A minimal, crash-tolerant MJPEG-in-AVI writer and reader.

Why our own container code: OpenCV's ``VideoWriter`` buffers internally and only writes the
AVI index and header sizes on ``release()``, so a killed recorder leaves a file OpenCV may
not open. Here every frame is one ``00dc`` chunk (a JPEG from ``cv2.imencode``) appended to
the ``movi`` list and flushed on demand; header sizes, frame counts and the ``idx1`` index
are written at :meth:`MjpegAviWriter.close`. The closed file is a standard AVI that
``cv2.VideoCapture`` (and ffmpeg, VLC, ...) reads; :func:`scan_avi` reads closed and
unclosed files alike by walking the chunks, stopping at the last complete one.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np

_AVIF_HASINDEX = 0x10
_AVIIF_KEYFRAME = 0x10


class AviError(ValueError):
    """The file is not an AVI this module can read."""


class MjpegAviWriter:
    """Append JPEG frames to ``path``; ``flush()`` makes them durable; ``close()`` finalises."""

    def __init__(self, path: str | Path, width: int, height: int, fps: float, quality: int = 95) -> None:
        self.path = Path(path)
        self.width, self.height, self.quality = int(width), int(height), int(quality)
        self._fps = Fraction(fps).limit_denominator(1000)
        self._f = open(self.path, "wb")
        self._index: list[tuple[int, int]] = []  # (offset from 'movi' fourcc, size)
        self._max_size = 0
        self._write_header()

    def _write_header(self) -> None:
        f = self._f
        w, h = self.width, self.height
        rate, scale = self._fps.numerator, self._fps.denominator
        us_per_frame = int(round(1e6 * scale / rate))
        avih = struct.pack("<14I", us_per_frame, 0, 0, _AVIF_HASINDEX, 0, 0, 1, 0, w, h, 0, 0, 0, 0)
        strh = struct.pack("<4s4sIHHIIIIIIII4h", b"vids", b"MJPG", 0, 0, 0, 0, scale, rate, 0, 0, 0,
                           0xFFFFFFFF, 0, 0, 0, w, h)
        strf = struct.pack("<IiiHH4sIiiII", 40, w, h, 1, 24, b"MJPG", w * h * 3, 0, 0, 0, 0)
        strl = b"strl" + b"strh" + struct.pack("<I", len(strh)) + strh + b"strf" + struct.pack("<I", len(strf)) + strf
        hdrl = b"hdrl" + b"avih" + struct.pack("<I", len(avih)) + avih + b"LIST" + struct.pack("<I", len(strl)) + strl
        f.write(b"RIFF" + struct.pack("<I", 0) + b"AVI ")
        self._avih_pos = 12 + 8 + 4 + 8  # RIFF hdr, LIST hdr, 'hdrl', 'avih'+size
        f.write(b"LIST" + struct.pack("<I", len(hdrl)) + hdrl)
        # strh starts after: hdrl fourcc(4) avih chunk(8+56) LIST(8) 'strl'(4) 'strh'+size(8)
        self._strh_pos = 12 + 8 + 4 + 8 + 56 + 8 + 4 + 8
        self._movi_pos = f.tell()
        f.write(b"LIST" + struct.pack("<I", 0) + b"movi")
        self._pos = f.tell()

    def write(self, image: np.ndarray) -> int:
        """Encode and append one frame (gray or BGR, the writer's size); returns its byte size."""
        if image.shape[0] != self.height or image.shape[1] != self.width:
            raise ValueError(f"frame is {image.shape[1]}x{image.shape[0]}, video is {self.width}x{self.height}")
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            raise ValueError("JPEG encoding failed")
        return self.write_jpeg(buf.tobytes())

    def write_jpeg(self, data: bytes) -> int:
        pad = len(data) & 1
        self._f.write(b"00dc" + struct.pack("<I", len(data)) + data + (b"\0" if pad else b""))
        self._index.append((self._pos - (self._movi_pos + 8), len(data)))
        self._pos += 8 + len(data) + pad
        self._max_size = max(self._max_size, len(data))
        return len(data)

    @property
    def frames(self) -> int:
        return len(self._index)

    def flush(self, fsync: bool = True) -> None:
        self._f.flush()
        if fsync:
            os.fsync(self._f.fileno())

    def abandon(self) -> None:
        """Close without finalising (an aborted recording stays an unclosed, scannable file)."""
        if not self._f.closed:
            self._f.flush()
            self._f.close()

    def close(self) -> None:
        """Write the index, patch the header sizes and counts, and close the file."""
        if self._f.closed:
            return
        f = self._f
        n = len(self._index)
        movi_end = self._pos
        idx = b"".join(struct.pack("<4sIII", b"00dc", _AVIIF_KEYFRAME, off, size) for off, size in self._index)
        f.seek(movi_end)
        f.write(b"idx1" + struct.pack("<I", len(idx)) + idx)
        end = f.tell()
        f.seek(4)
        f.write(struct.pack("<I", end - 8))
        f.seek(self._movi_pos + 4)
        f.write(struct.pack("<I", movi_end - (self._movi_pos + 8)))
        f.seek(self._avih_pos + 16)  # dwTotalFrames
        f.write(struct.pack("<I", n))
        f.seek(self._avih_pos + 28)  # dwSuggestedBufferSize
        f.write(struct.pack("<I", self._max_size))
        f.seek(self._strh_pos + 32)  # dwLength
        f.write(struct.pack("<II", n, self._max_size))
        f.flush()
        os.fsync(f.fileno())
        f.close()


@dataclass
class AviScan:
    """Chunks of a (possibly unclosed) MJPEG AVI."""

    handler: str  # stream fourcc, e.g. "MJPG"
    width: int
    height: int
    offsets: np.ndarray  # (M,) int64 file offset of each frame's JPEG data
    sizes: np.ndarray  # (M,) int64
    finalised: bool  # header sizes and index written (a clean close)
    truncated: bool  # the last chunk was cut short (or garbage followed)


def scan_avi(path: str | Path) -> AviScan:
    """Walk the chunks of an AVI written by :class:`MjpegAviWriter` (or any single-stream AVI)."""
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(12)
        if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"AVI ":
            raise AviError(f"{path}: not an AVI file (no RIFF/AVI header)")
        riff_size = struct.unpack("<I", head[4:8])[0]
        handler, width, height = "", 0, 0
        offsets: list[int] = []
        sizes: list[int] = []
        finalised = False
        truncated = False
        pos = 12
        while pos + 8 <= size:
            f.seek(pos)
            cid, csize = struct.unpack("<4sI", f.read(8))
            kind = f.read(4) if cid == b"LIST" else b""
            if kind == b"hdrl":
                handler, width, height = _stream_header(f.read(csize - 4), handler, width, height)
            elif kind == b"movi":
                finalised, truncated = _scan_movi(f, pos, csize, size, riff_size, offsets, sizes)
                break
            pos += 8 + csize + (csize & 1)
        else:
            if not offsets and pos < size:
                truncated = True
    if not handler:
        raise AviError(f"{path}: no video stream header (hdrl/strh) found")
    return AviScan(handler, width, height, np.asarray(offsets, np.int64), np.asarray(sizes, np.int64),
                   finalised, truncated)


def _stream_header(body: bytes, handler: str, width: int, height: int) -> tuple[str, int, int]:
    """The stream fourcc (strh) and frame size (strf) of an ``hdrl`` list's body; the given ones where absent."""
    i = body.find(b"strh")
    if i >= 0:
        handler = body[i + 12 : i + 16].decode("latin-1")
    j = body.find(b"strf")
    if j >= 0:
        width, height = struct.unpack("<ii", body[j + 12 : j + 20])
    return handler, width, height


def _scan_movi(f: BinaryIO, pos: int, csize: int, size: int, riff_size: int, offsets: list[int],
               sizes: list[int]) -> tuple[bool, bool]:
    """Walk the ``movi`` list at ``pos`` (file ``size`` bytes), appending each frame's data offset and size;
    returns (finalised, truncated)."""
    finalised = riff_size > 0  # RIFF and movi sizes are patched at close (0 while recording)
    truncated = False
    end = pos + 8 + csize if finalised else size
    p = pos + 12
    while p + 8 <= min(end, size):
        f.seek(p)
        hdr = f.read(8)
        fid, fsize = struct.unpack("<4sI", hdr)
        if fid == b"idx1" and not finalised:
            break
        if not (fid[2:] in (b"dc", b"db") or fid == b"JUNK" or fid[:2] == b"ix"):
            truncated = True
            break
        if p + 8 + fsize > size:
            truncated = True
            break
        if fid[2:] in (b"dc", b"db"):
            offsets.append(p + 8)
            sizes.append(fsize)
        p += 8 + fsize + (fsize & 1)
    else:
        if p < min(end, size) or (finalised and end > size):
            truncated = True
    if finalised and end > size:
        truncated = True
    return finalised, truncated


def read_jpeg_frame(f, offset: int, size: int, color: bool = False) -> np.ndarray | None:
    """Decode one frame at ``offset`` of an open file; None when the bytes are not a JPEG."""
    f.seek(offset)
    buf = np.frombuffer(f.read(size), np.uint8)
    if buf.size != size:
        return None
    return cv2.imdecode(buf, cv2.IMREAD_COLOR if color else cv2.IMREAD_GRAYSCALE)
