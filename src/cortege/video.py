"""Frame writers of cortege's animations: GIF streamed frame by frame through Pillow, MP4 through
the ffmpeg binary of imageio-ffmpeg (the optional extra ``video``).

Both take frames as RGBA arrays, shape (height, width, 4), uint8, one at a time, and hold at most
two of them: a 1000-frame animation costs no more memory than a 10-frame one.

- :class:`GifWriter` writes a GIF89a file (GIF89a specification, W3C/CompuServe 1990) with one
  global 256-colour palette fixed before the first frame (:func:`palette_from`, maximum coverage
  over sample frames), so colours do not flicker between frames and each frame maps to it by a
  nearest-colour lookup (~1 ms at 768 × 576).  Each frame stores only the rectangle that changed
  since the previous one (disposal 1: the rest stays), LZW-coded by Pillow's GIF encoder
  (``PIL.GifImagePlugin.getdata``).  Delays are whole hundredths of a second, so a GIF plays
  exactly only at ``fps`` in :data:`GIF_FPS` (browsers clamp delays under 20 ms to 100 ms).
  matplotlib's ``PillowWriter`` keeps every frame in memory as RGBA and Pillow then builds an
  adaptive palette per frame (~0.4 s each): minutes for 1000 frames, which is why it is not used.
- :class:`Mp4Writer` pipes the frames into ffmpeg (H.264, yuv420p, ``+faststart``), which needs
  the frame's width and height to be multiples of 16 (:data:`MACRO_BLOCK`) to avoid a rescale.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
from PIL import Image

from .errors import CortegeError

#: frame rates a GIF plays exactly: 100/fps a whole number of hundredths of a second, delay ≥ 20 ms
GIF_FPS = (1, 2, 4, 5, 10, 20, 25, 50)
#: MP4 frame sizes are multiples of this (H.264 macro blocks; imageio-ffmpeg rescales otherwise)
MACRO_BLOCK = 16


class VideoUnavailable(CortegeError, ImportError):
    """MP4 was asked for without the ffmpeg binary of imageio-ffmpeg (the extra ``video``)."""


def palette_from(samples: list[np.ndarray], colours: int = 256) -> Image.Image:
    """A 'P' image whose palette is Pillow's maximum-coverage quantisation of the sample frames
    ``samples`` (each (h, w, 4) or (h, w, 3) uint8), stacked: the GIF's global palette.  Maximum
    coverage keeps rare colours (a robot's few pixels) that median cut merges into their neighbours."""
    if not samples:
        raise ValueError("palette_from needs at least one sample frame")
    stacked = np.concatenate([s[..., :3] for s in samples], axis=0)
    return _rgb_image(stacked).quantize(colours, method=Image.Quantize.MAXCOVERAGE,
                                                    dither=Image.Dither.NONE)


def _rgb_image(frame: np.ndarray) -> Image.Image:
    """An RGB image of an (h, w, 3 or 4) uint8 frame (RGBA converted by Pillow, without a numpy copy)."""
    frame = np.ascontiguousarray(frame)
    mode = "RGBA" if frame.shape[2] == 4 else "RGB"
    image = Image.frombuffer(mode, (frame.shape[1], frame.shape[0]), frame, "raw", mode, 0, 1)
    return image.convert("RGB") if mode == "RGBA" else image


def gif_delay_cs(fps: float) -> int:
    """The GIF frame delay in hundredths of a second for ``fps``; a ValueError unless ``fps`` is one
    of :data:`GIF_FPS`."""
    if fps not in GIF_FPS:
        raise ValueError(f"a GIF plays {fps:g} frames per second only approximately: choose fps in "
                         f"{', '.join(map(str, GIF_FPS))}")
    return round(100 / fps)


class GifWriter:
    """Streams RGBA frames into a looping GIF at ``path`` (see the module's docstring).

    size    : (width, height) in pixels of every frame;
    fps     : one of :data:`GIF_FPS` (each frame's delay is 100/fps hundredths of a second);
    palette : the global palette, a 'P' image (:func:`palette_from`).
    """

    def __init__(self, path: str | Path, size: tuple[int, int], fps: float, palette: Image.Image) -> None:
        from PIL.GifImagePlugin import getdata  # Pillow's LZW coding of one frame

        self._getdata = getdata
        self.size = (int(size[0]), int(size[1]))
        self.delay_ms = 10 * gif_delay_cs(fps)
        self.palette = palette
        self.frames = 0
        self._previous: np.ndarray | None = None
        self._fp = open(path, "wb")
        rgb = bytes(palette.getpalette("RGB")[:768]).ljust(768, b"\0")
        w, h = self.size
        self._fp.write(b"GIF89a" + struct.pack("<HHBBB", w, h, 0x80 | 0x70 | 7, 0, 0) + rgb
                       + b"!\xff\x0bNETSCAPE2.0\x03\x01" + struct.pack("<H", 0) + b"\0")  # loop for ever

    def write(self, rgba: np.ndarray) -> None:
        """Append one frame, shape (height, width, 3 or 4), uint8."""
        h, w = rgba.shape[:2]
        if (w, h) != self.size:
            raise ValueError(f"frame of {w}×{h} pixels in a GIF of {self.size[0]}×{self.size[1]}")
        frame = _rgb_image(rgba).quantize(palette=self.palette, dither=Image.Dither.NONE)
        index = np.asarray(frame)
        box = (0, 0, w, h)
        if self._previous is not None:
            changed = index != self._previous
            rows, cols = np.flatnonzero(changed.any(axis=1)), np.flatnonzero(changed.any(axis=0))
            # an unchanged frame is still a frame (one pixel rewritten): the frame count is the clock
            box = (0, 0, 1, 1) if rows.size == 0 else (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)
        self._previous = index
        part = frame if box == (0, 0, w, h) else frame.crop(box)
        for chunk in self._getdata(part, box[:2], duration=self.delay_ms, disposal=1):
            self._fp.write(chunk)
        self.frames += 1

    def close(self) -> None:
        if not self._fp.closed:
            self._fp.write(b";")  # the GIF trailer
            self._fp.close()

    def abort(self) -> None:
        self._fp.close()


def ffmpeg_exe() -> str:
    """The ffmpeg binary of imageio-ffmpeg, or :class:`VideoUnavailable` saying how to install it."""
    try:
        import imageio_ffmpeg
    except ImportError:
        raise VideoUnavailable("an MP4 needs imageio-ffmpeg, which brings its own ffmpeg: "
                               "pip install 'cortege[video]' (or write a .gif)") from None
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError as exc:  # installed without a binary for this platform
        raise VideoUnavailable(f"imageio-ffmpeg found no ffmpeg binary ({exc}); pip install 'cortege[video]' on a "
                               "supported platform, or set IMAGEIO_FFMPEG_EXE to an ffmpeg, or write a .gif") from None


class Mp4Writer:
    """Pipes RGBA frames into ffmpeg: an H.264 MP4 (yuv420p, CRF 23, ``+faststart``) at ``path``.

    size : (width, height) in pixels, each a multiple of :data:`MACRO_BLOCK`; fps : frames per second.
    """

    def __init__(self, path: str | Path, size: tuple[int, int], fps: float) -> None:
        ffmpeg_exe()  # VideoUnavailable, with the fix, before any work
        import imageio_ffmpeg

        w, h = int(size[0]), int(size[1])
        if w % MACRO_BLOCK or h % MACRO_BLOCK:
            raise ValueError(f"an MP4 frame must be a multiple of {MACRO_BLOCK} pixels each way; got {w}×{h}")
        self.size, self.frames = (w, h), 0
        # the file's name may not end in .mp4 (it is written under a temporary name): say the format
        self._gen = imageio_ffmpeg.write_frames(str(path), (w, h), pix_fmt_in="rgba", fps=float(fps),
                                                codec="libx264", quality=None, macro_block_size=MACRO_BLOCK,
                                                ffmpeg_log_level="error",
                                                output_params=["-crf", "23", "-movflags", "+faststart", "-f", "mp4"])
        self._gen.send(None)

    def write(self, rgba: np.ndarray) -> None:
        """Append one frame, shape (height, width, 4), uint8."""
        h, w = rgba.shape[:2]
        if (w, h) != self.size or rgba.shape[2] != 4:
            raise ValueError(f"an RGBA frame of {self.size[0]}×{self.size[1]} pixels is needed; got {rgba.shape}")
        self._gen.send(np.ascontiguousarray(rgba))
        self.frames += 1

    def close(self) -> None:
        self._gen.close()

    def abort(self) -> None:
        self._gen.close()


__all__ = ["GIF_FPS", "MACRO_BLOCK", "GifWriter", "Mp4Writer", "VideoUnavailable", "ffmpeg_exe", "gif_delay_cs",
           "palette_from"]
