import numpy as np
import pytest
from hullsplat.tools.video import VideoWriter


def test_writes_a_browser_playable_h264_mp4(tmp_path):
    import av

    path = tmp_path / "v.mp4"
    frames = [np.full((33, 48, 3), 10 * i, np.uint8) for i in range(6)]
    with VideoWriter(path, fps=12) as video:
        for f in frames:
            video.write(f)
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        assert stream.codec_context.pix_fmt == "yuv420p"
        assert (stream.width, stream.height) == (48, 34)  # odd height padded to even
        decoded = [f.to_ndarray(format="rgb24") for f in container.decode(stream)]
    assert len(decoded) == 6
    # flat grey frames survive x264 at crf 20 within a few levels
    assert abs(float(decoded[3][:33].mean()) - 30) < 3
    with open(path, "rb") as fh:  # faststart: the moov atom precedes mdat
        head = fh.read(4096)
    assert head.find(b"moov") != -1 and (
        head.find(b"mdat") == -1 or head.find(b"moov") < head.find(b"mdat")
    )


def test_frames_are_stamped_n_over_fps_and_encode_to_the_same_bytes(tmp_path):
    import av

    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 256, (64, 80, 3), dtype=np.uint8) for _ in range(8)]
    paths = [tmp_path / f"v{k}.mp4" for k in range(3)]
    for path in paths:
        with VideoWriter(path, fps=24) as video:
            for f in frames:
                video.write(f)
    with av.open(str(paths[0])) as container:
        times = [float(f.time) for f in container.decode(video=0)]
    assert times == pytest.approx([n / 24 for n in range(8)], abs=1e-6)
    data = [p.read_bytes() for p in paths]
    assert data[1] == data[0] and data[2] == data[0]
    # x264 states its settings in the stream: one thread, the setting that makes the same
    # frames give the same bytes (frame threads gave two different files in six encodings
    # of the demo's 48 frames; they rarely show it on frames as small as these)
    assert b" threads=1 " in data[0]


def test_a_failed_write_leaves_no_file(tmp_path):
    path = tmp_path / "v.mp4"
    with pytest.raises(ValueError, match="frame: expected"):
        with VideoWriter(path) as video:
            video.write(np.zeros((16, 16, 3), np.uint8))
            video.write(np.zeros((16, 32, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []


ENCODE = """
import sys
import numpy as np
from hullsplat.tools.video import VideoWriter
height = int(sys.argv[2])
y, x = np.mgrid[0:height, 0:2446].astype(np.float32)
with VideoWriter(sys.argv[1], fps=30) as video:
    for i in range(12):
        # smooth shading and a moving disc, up to the right edge, like a relit frame
        r = np.hypot(x - 2300 - 8 * i, y - height / 2)
        img = np.stack([x / 10, y / 2, 128 + 100 * np.sin(x / 40 + i / 3)], -1) % 256
        img[r < height / 3] = (230, 180, 140)
        video.write(img.astype(np.uint8))
"""


def test_the_same_frames_give_the_same_bytes_whatever_memory_held(tmp_path):
    import os
    import subprocess
    import sys

    import av

    # glibc's MALLOC_PERTURB_ fills the memory it hands out with a given byte: the encoder
    # read memory it had not written beyond rows of widths that are not multiples of 128
    # (the same frames gave a different file for each byte); 2446 is a relit Panoptic frame
    paths = [tmp_path / f"v{b}.mp4" for b in (37, 123)]
    for b, path in zip((37, 123), paths, strict=True):
        env = {**os.environ, "MALLOC_PERTURB_": str(b)}
        subprocess.run([sys.executable, "-c", ENCODE, str(path), "128"], check=True, env=env)
    assert paths[0].read_bytes() == paths[1].read_bytes()
    with av.open(str(paths[0])) as container:  # coded wider, shown as written
        frame = next(container.decode(video=0))
        assert (frame.width, frame.height) == (2446, 128)
