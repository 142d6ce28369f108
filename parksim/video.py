"""H.264 MP4 video files that browsers and common players open: the one video writer of the project.

``parksim replay`` and the closed-loop failure videos write through :class:`VideoWriter`, which
uses PyAV (FFmpeg's libraries; the ``av`` wheels bundle libx264): H.264 (High profile),
``yuv420p`` pixels, constant frame rate, the ``moov`` index at the start of the file
(``+faststart``, so a browser plays it while it loads). Frames are ``(H, W, 3)`` uint8 arrays, RGB
or BGR (OpenCV drawings); odd sizes are padded by repeating the last row/column (4:2:0 needs
even sizes).
The file is written as ``<name>.tmp.mp4`` and renamed into place when complete, so an interrupted
run leaves no half video.

    with VideoWriter("replay.mp4", fps=5.0, channels="bgr") as vw:
        for img in frames:
            vw.write(img)
"""

from __future__ import annotations

import math
import os
from fractions import Fraction
from pathlib import Path

import numpy as np

CODEC = "libx264"
PIXEL_FORMAT = "yuv420p"
VIDEO_FORMATS = (".mp4",)


class VideoWriter:
    """Context manager writing an H.264 ``.mp4`` at ``fps`` frames per second (see the module doc).

    ``channels`` is ``"rgb"`` or ``"bgr"``: the channel order of the frames passed to :meth:`write`.
    ``crf`` is x264's constant rate factor (lower: better and bigger; 23 is its default).
    """

    def __init__(self, path: str | os.PathLike, fps: float, channels: str = "rgb", crf: int = 23):
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be positive, got {fps}")
        if channels not in ("rgb", "bgr"):
            raise ValueError(f"channels must be 'rgb' or 'bgr', got {channels!r}")
        self.path = Path(path)
        if self.path.suffix.lower() not in VIDEO_FORMATS:
            raise ValueError(f"video files end in .mp4: {self.path}")
        self.tmp = self.path.with_name(self.path.stem + ".tmp.mp4")
        self.fps = Fraction(fps).limit_denominator(1001)
        self.channels = channels
        self.crf = int(crf)
        self.frames = 0
        self._container = None
        self._stream = None
        self._size: tuple[int, int] | None = None  # padded (height, width)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def _open(self, h: int, w: int) -> None:
        import av

        self._size = (h + h % 2, w + w % 2)
        self.tmp.unlink(missing_ok=True)
        self._container = av.open(str(self.tmp), mode="w", format="mp4", options={"movflags": "+faststart"})
        st = self._container.add_stream(CODEC, rate=self.fps)
        st.height, st.width = self._size
        st.pix_fmt = PIXEL_FORMAT
        st.options = {"crf": str(self.crf), "preset": "medium", "profile": "high"}
        self._stream = st

    def write(self, img: np.ndarray) -> None:
        """Append one ``(H, W, 3)`` uint8 frame (every frame the size of the first)."""
        import av

        img = np.asarray(img)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"a video frame is an (H, W, 3) uint8 array, got {img.shape} {img.dtype}")
        if self._container is None:
            self._open(*img.shape[:2])
        h, w = self._size
        if img.shape[0] not in (h, h - 1) or img.shape[1] not in (w, w - 1):
            raise ValueError(f"frame {self.frames} is {img.shape[1]}x{img.shape[0]}, the video {w}x{h}")
        if img.shape[:2] != (h, w):
            img = np.pad(img, ((0, h - img.shape[0]), (0, w - img.shape[1]), (0, 0)), mode="edge")
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format=f"{self.channels}24")
        frame.pts = self.frames
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        """Flush the encoder, finish the file and rename it into place (a video needs a frame)."""
        if self._container is None:
            raise ValueError("a video needs at least one frame")
        try:
            for packet in self._stream.encode():
                self._container.mux(packet)
            self._container.close()
            self._container = None
            os.replace(self.tmp, self.path)
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        """Drop the partial file."""
        if self._container is not None:
            try:
                self._container.close()
            except Exception:  # noqa: BLE001 - the file is being discarded
                pass
            self._container = None
        self.tmp.unlink(missing_ok=True)


def probe(path: str | os.PathLike) -> dict:
    """``{"codec", "pix_fmt", "width", "height", "frames", "fps"}`` of a video file's first video
    stream (read with PyAV, i.e. FFmpeg's demuxer; the frame count by decoding)."""
    import av

    with av.open(str(path)) as c:
        st = c.streams.video[0]
        n = sum(1 for _ in c.decode(st))
        return {"codec": st.codec_context.name, "pix_fmt": st.codec_context.pix_fmt, "width": st.width,
                "height": st.height, "frames": n, "fps": float(st.average_rate or 0)}
