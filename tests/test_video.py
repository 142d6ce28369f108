"""The shared H.264 video writer (parksim.video) and ``parksim replay``'s video: codec h264,
yuv420p, every frame, the right colours, odd sizes padded, no file left after a failure."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("av")

from parksim.video import VideoWriter, probe  # noqa: E402


def _frames(n: int, h: int, w: int) -> list[np.ndarray]:
    out = []
    for i in range(n):
        img = np.zeros((h, w, 3), np.uint8)
        img[..., 0] = 200  # channel 0: red in RGB, blue in BGR
        img[h // 3: 2 * h // 3, (7 * i) % (w - 40): (7 * i) % (w - 40) + 40] = 255
        out.append(img)
    return out


@pytest.mark.parametrize("channels, rgb0", [("rgb", (200, 0, 0)), ("bgr", (0, 0, 200))])
def test_h264_mp4_with_every_frame_and_the_right_colours(tmp_path, channels, rgb0):
    import av

    path = tmp_path / "v.mp4"
    with VideoWriter(path, fps=5.0, channels=channels) as vw:
        for img in _frames(11, 301, 401):  # odd: padded to 302 x 402
            vw.write(img)
    info = probe(path)
    assert info == {"codec": "h264", "pix_fmt": "yuv420p", "width": 402, "height": 302, "frames": 11, "fps": 5.0}
    with av.open(str(path)) as c:
        first = next(c.decode(video=0)).to_ndarray(format="rgb24")
    assert np.abs(first[20, 20].astype(int) - rgb0).max() <= 6  # lossy, but the colour survives
    assert np.abs(first[-1, 20].astype(int) - rgb0).max() <= 6  # the padding repeats the last row
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.mp4"]


def test_a_failure_leaves_no_video(tmp_path):
    path = tmp_path / "v.mp4"
    with pytest.raises(ValueError, match="the video 402x302"):
        with VideoWriter(path, fps=5.0) as vw:
            vw.write(_frames(1, 302, 402)[0])
            vw.write(np.zeros((100, 100, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError):
        VideoWriter(tmp_path / "v.avi", fps=5.0)
    with pytest.raises(ValueError):
        VideoWriter(path, fps=0.0)
