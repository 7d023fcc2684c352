"""Per-camera footage: videos (MP4/H.264, AVI/MJPEG, MKV) and folders of frames, frame by frame.

Every video is written here with PyAV, 64x48 and a few dozen frames. Frame ``i`` is a flat
grey of level ``20 + 5 i`` with a small bright square moving across it, so a decoded frame
says which frame it is (its median level, within the codecs' error of a level or two).
"""

import random
import warnings
from fractions import Fraction

import cv2
import numpy as np
import pytest
from hullsplat.hull.dataset import DatasetError
from hullsplat.hull.footage import (
    FrameSequence,
    check_sequences,
    median_plate,
    natural_key,
    open_sequence,
    parse_frame_range,
)

W, H = 64, 48


def numbered_frame(i: int) -> np.ndarray:
    """(H, W, 3) uint8: grey 20 + 5 i, a 8x8 white square at x = 2 i (mod 56)."""
    img = np.full((H, W, 3), 20 + 5 * i, np.uint8)
    x = (2 * i) % (W - 8)
    img[20:28, x : x + 8] = 250
    return img


def frame_number(img: np.ndarray) -> int:
    """The ``i`` of a decoded :func:`numbered_frame` (its median grey level)."""
    return int(round((float(np.median(img[..., 1])) - 20) / 5))


def write_video(path, frames, codec="libx264", rate=Fraction(5, 2), options=None):
    """Write (N, H, W, 3) uint8 RGB frames with PyAV: MJPEG as yuvj420p, others yuv420p."""
    import av

    with av.open(str(path), mode="w") as container:
        stream = container.add_stream(codec, rate=rate)
        stream.width, stream.height = frames[0].shape[1], frames[0].shape[0]
        stream.pix_fmt = "yuvj420p" if codec == "mjpeg" else "yuv420p"
        # MJPEG at 4 Mbit/s: ~1 kB a frame here, near-lossless (FFmpeg's default, 200 kbit/s,
        # shrinks the frames as it goes).
        bitrate = {"b": "4000000"} if codec == "mjpeg" else {}
        stream.options = {"threads": "1", **bitrate, **(options or {})}
        for img in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


# x264: a keyframe every 6 frames and 2 B-frames, so frames are stored out of order and a
# random read must seek to a keyframe and decode forward. MJPEG: every frame a keyframe.
FORMATS = {
    "mp4-h264": ("clip.mp4", "libx264", {"g": "6", "bf": "2", "crf": "12"}),
    "avi-mjpeg": ("clip.avi", "mjpeg", {}),
    "mkv-h264": ("clip.mkv", "libx264", {"g": "6", "bf": "2", "crf": "12"}),  # no frame count
}


@pytest.fixture(params=sorted(FORMATS))
def clip(request, tmp_path):
    name, codec, options = FORMATS[request.param]
    frames = [numbered_frame(i) for i in range(30)]
    return write_video(tmp_path / name, frames, codec, Fraction(5, 2), options)


# ------------------------------------------------------------------ videos
def test_video_count_rate_size_and_frame_identity(clip):
    with open_sequence(clip) as seq:
        assert isinstance(seq, FrameSequence) and seq.kind == "video"
        assert seq.num_frames == 30 and len(seq) == 30
        assert isinstance(seq.fps, Fraction) and seq.fps == Fraction(5, 2)  # 2.5 stays 2.5
        assert seq.size == (W, H) and seq.path == clip and seq.files == (clip,)
        got = list(seq.frames())
        assert [i for i, _ in got] == list(range(30))
        for i, img in got:
            assert img.dtype == np.uint8 and img.shape == (H, W, 3)
            assert frame_number(img) == i
            # Lossy codecs, flat grey: within a few levels of what was written (crf 12, 4 Mbit/s).
            assert np.abs(img.astype(int) - numbered_frame(i)).mean() < 3
        assert seq.opens == 1  # one pass, one open


def test_random_reads_equal_the_sequential_decode(clip):
    with open_sequence(clip) as seq:
        sequential = [img for _, img in seq.frames()]
        order = list(range(seq.num_frames))
        random.Random(1).shuffle(order)
        for i in order:
            assert np.array_equal(seq.read(i), sequential[i]), i
        assert seq.seeks > 0  # backward reads seek (to a keyframe), not re-decode the file
        back = seq.read(29), seq.read(3)  # far backward, then forward again
        assert np.array_equal(back[0], sequential[29]) and np.array_equal(back[1], sequential[3])


def test_increasing_indices_decode_once_without_seeking(clip):
    with open_sequence(clip) as seq:
        sequential = [img for _, img in seq.frames()]
        seq.read(0)  # rewind (frame 0 is kept: no decoding)
        opens, seeks = seq.opens, seq.seeks
        wanted = [2, 3, 20, 28, 29]  # gaps longer than a forward read, still no seek
        got = list(seq.frames(wanted))
        assert [i for i, _ in got] == wanted
        assert all(np.array_equal(img, sequential[i]) for i, img in got)
        assert seq.seeks == seeks and seq.opens <= opens + 1


def test_frames_are_new_arrays_and_close_reopens(clip):
    seq = open_sequence(clip)
    a = seq.read(5)
    a[:] = 0
    assert frame_number(seq.read(5)) == 5  # the caller's edit does not reach the cache
    seq.close()
    opens = seq.opens
    assert frame_number(seq.read(7)) == 7  # a closed sequence opens its file again
    assert seq.opens == opens + 1
    seq.close()
    seq.close()  # twice is fine


@pytest.mark.parametrize("name", ["full.avi", "full.mp4"])
def test_frame_count_of_a_truncated_video_is_what_the_file_holds(tmp_path, name):
    import av

    # Noisy frames (a few kB each, more than the AVI header), so that part of the file
    # holds several whole frames. The MP4 has its sample table up front (faststart), as a
    # camera that writes a fixed-size header does.
    noise = np.random.default_rng(0).integers(-12, 13, (H, W, 3))
    frames = [np.clip(numbered_frame(i) + noise, 0, 255).astype(np.uint8) for i in range(20)]
    codec = "mjpeg" if name.endswith(".avi") else "libx264"
    path = tmp_path / name
    with av.open(str(path), mode="w", options={"movflags": "+faststart"}) as container:
        stream = container.add_stream(codec, rate=Fraction(5, 2))
        stream.width, stream.height = W, H
        stream.pix_fmt = "yuvj420p" if codec == "mjpeg" else "yuv420p"
        stream.options = {"b": "4000000"} if codec == "mjpeg" else {"g": "5", "crf": "12"}
        for img in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    data = path.read_bytes()
    cut = tmp_path / f"cut{path.suffix}"
    cut.write_bytes(data[: len(data) * 2 // 3])  # a recording that stopped two thirds in
    with av.open(str(cut)) as c:
        declared = c.streams.video[0].frames
    with open_sequence(cut) as seq:
        assert declared == 20  # the header still says 20
        assert 5 <= seq.num_frames < 20
        # The frames before the cut decode; the last ones may be cut in the middle (or
        # lack the frames they refer to), and then decoding them is an error naming the
        # file, not a grey picture.
        for i in range(seq.num_frames - 4):
            assert frame_number(seq.read(i)) == i
        try:
            list(seq.frames())
        except DatasetError as e:
            assert str(cut) in str(e)


def test_an_mp4_cut_before_its_sample_table_is_not_readable(tmp_path):
    path = write_video(tmp_path / "a.mp4", [numbered_frame(i) for i in range(10)])
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(path.read_bytes()[:-200])  # the moov atom at the end is lost
    with pytest.raises(DatasetError, match=r"cut.mp4: (not a readable video|video has no frames)"):
        open_sequence(cut)


# ------------------------------------------------------------------ folders
def test_folder_of_frames_in_natural_order(tmp_path):
    folder = tmp_path / "cam_00"
    folder.mkdir()
    numbers = [0, 1, 2, 9, 10, 11, 100]
    for k, n in enumerate(numbers):
        cv2.imwrite(str(folder / f"frame_{n}.png"), numbered_frame(k)[..., ::-1])
    cv2.imwrite(str(folder / ".frame_5.png"), numbered_frame(40))  # hidden: ignored
    (folder / "notes.txt").write_text("not a frame")
    (folder / "sub").mkdir()
    cv2.imwrite(str(folder / "sub" / "frame_3.png"), numbered_frame(41))
    with open_sequence(folder) as seq:
        assert seq.kind == "images" and seq.fps is None and seq.size == (W, H)
        assert [p.name for p in seq.files] == [f"frame_{n}.png" for n in numbers]
        assert seq.num_frames == len(numbers)
        for k in range(len(numbers)):
            assert np.array_equal(seq.read(k), numbered_frame(k))  # PNG: exact, RGB order
        assert [i for i, _ in seq.frames([6, 0])] == [6, 0]
        assert seq.frame_name(3) == str(folder / "frame_9.png")
    assert sorted(["f10", "f9", "f09", "F1", "f"], key=natural_key) == [
        "f",
        "F1",
        "f09",
        "f9",
        "f10",
    ]


@pytest.mark.parametrize("suffix", [".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm"])
def test_every_image_suffix_reads_as_one_frame(tmp_path, suffix):
    path = tmp_path / f"plate{suffix.upper() if suffix == '.jpg' else suffix}"
    cv2.imwrite(str(path), numbered_frame(7)[..., ::-1])
    with open_sequence(path) as seq:
        assert (seq.num_frames, seq.fps, seq.size, seq.kind) == (1, None, (W, H), "images")
        img = seq.read(0)
    err = np.abs(img.astype(int) - numbered_frame(7))
    if suffix in (".jpg", ".jpeg"):  # lossy: ringing at the square's edges only
        assert err.mean() < 2
    else:
        assert err.max() == 0


# ------------------------------------------------------------------ frame ranges
@pytest.mark.parametrize(
    ("text", "total", "expected"),
    [
        ("10:", 40, range(10, 40)),
        (":40:2", 100, range(0, 40, 2)),
        ("::5", 12, range(0, 12, 5)),
        ("5", 40, range(5, 6)),  # a bare number: that frame alone
        ("-1", 40, range(39, 40)),
        ("-10:", 40, range(30, 40)),
        ("0:1000", 40, range(0, 40)),  # a stop past the end is cut, as a slice does
        (" 3 : 7 ", 40, range(3, 7)),
        ("3:7:", 40, range(3, 7)),
        (":", 4, range(0, 4)),
    ],
)
def test_parse_frame_range(text, total, expected):
    assert parse_frame_range(text, total) == expected


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("5:3", r"--frames: '5:3' selects no frame, the footage has 40 frames \(0..39\)"),
        ("50:60", r"--frames: '50:60' selects no frame"),
        ("::0", r"--frames: expected a step >= 1 \(frames go forward\), got 0"),
        ("10:0:-1", r"--frames: expected a step >= 1 .*got -1"),
        ("40", r"--frames: frame 40 does not exist, the footage has 40 frames"),
        ("-41", r"--frames: frame -41 does not exist"),
        ("a:b", r"--frames: expected START:STOP:STEP .*'a' is not an integer"),
        ("1.5:", r"--frames: expected START:STOP:STEP"),
        ("1:2:3:4", r"--frames: expected START:STOP:STEP"),
        ("", r"--frames: expected START:STOP:STEP .*got an empty value"),
    ],
)
def test_parse_frame_range_rejects(text, message):
    with pytest.raises(ValueError, match=message):
        parse_frame_range(text, 40)


# ------------------------------------------------------------------ rigs
def test_check_sequences_lengths_and_rates(tmp_path):
    frames = [numbered_frame(i) for i in range(12)]
    a = write_video(tmp_path / "a.avi", frames, "mjpeg")
    b = write_video(tmp_path / "b.avi", frames[:10], "mjpeg")
    c = write_video(tmp_path / "c.avi", frames, "mjpeg", rate=Fraction(3))
    with open_sequence(a) as sa, open_sequence(b) as sb, open_sequence(c) as sc:
        assert check_sequences([sa, sa], ["left", "right"]) == range(12)
        with pytest.raises(
            DatasetError,
            match=r"lengths differ: camera 'right' \(.*b.avi\) has 10 frames, camera 'left' "
            r"\(.*a.avi\) has 12; give --frames with a range every camera has \(e.g. 0:10\)",
        ):
            check_sequences([sa, sb], ["left", "right"])
        # A range that both have: the lengths may differ.
        assert check_sequences([sa, sb], ["left", "right"], range(2, 10, 2)) == range(2, 10, 2)
        with pytest.raises(
            ValueError, match=r"--frames 0:11: asks for frame 10, but camera 'right' .* has only 10"
        ):
            check_sequences([sa, sb], ["left", "right"], range(0, 11))
        # Frame rates must agree, whatever the range.
        with pytest.raises(
            DatasetError,
            match=r"frame rates differ: camera 'left' \(.*a.avi\) runs at 2.5 fps, camera "
            r"'top' \(.*c.avi\) at 3 fps",
        ):
            check_sequences([sa, sc], ["left", "top"], range(0, 5))
        with pytest.raises(ValueError, match="names: expected 2 to match the sequences, got 1"):
            check_sequences([sa, sb], ["left"])


def test_check_sequences_does_not_compare_a_folders_rate(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(12):
        cv2.imwrite(str(folder / f"{i}.png"), numbered_frame(i))
    video = write_video(tmp_path / "v.mp4", [numbered_frame(i) for i in range(12)])
    with open_sequence(folder) as sf, open_sequence(video) as sv:
        assert check_sequences([sf, sv], ["folder", "video"]) == range(12)


# ------------------------------------------------------------------ plates
def test_median_plate_removes_a_moving_object(tmp_path):
    rng = np.random.default_rng(4)
    # A smooth textured background, sensor noise, and a dark 10x10 box crossing the view at
    # 3 px a frame: any pixel is covered in at most 4 of the 40 frames.
    # (Grey, so that the codec's halved chroma resolution does not blur colour edges.)
    grey = cv2.resize(rng.uniform(60, 200, (6, 8)).astype(np.float32), (W, H))
    tex = np.repeat(grey[..., None], 3, axis=2)
    frames = []
    for i in range(40):
        img = tex + rng.normal(0, 3, tex.shape)
        x = 3 * i - 40
        img[18:28, max(x, 0) : max(x + 10, 0)] = (10, 10, 10)
        frames.append(np.clip(np.round(img), 0, 255).astype(np.uint8))
    path = write_video(tmp_path / "background.mp4", frames, options={"crf": "8"})
    plate = median_plate(path, max_frames=15)
    assert plate.dtype == np.uint8 and plate.shape == (H, W, 3)
    err = np.abs(plate.astype(np.float32) - tex)
    # The box (70..190 levels below the background) is gone: no pixel is off by more than
    # the codec's and the noise's share (measured max ~10 levels, mean ~1.2).
    assert err.max() < 20 and err.mean() < 2.5
    with open_sequence(path) as seq:
        one = seq.read(20).astype(np.float32)
    assert np.abs(one - tex).max() > 100  # a single frame has the box
    assert np.abs(np.mean(frames, axis=0) - tex).max() > 15  # and a mean keeps its trace


def test_median_plate_of_one_image_and_of_a_folder(tmp_path):
    img = numbered_frame(3)
    cv2.imwrite(str(tmp_path / "plate.png"), img[..., ::-1])
    assert np.array_equal(median_plate(tmp_path / "plate.png"), img)
    folder = tmp_path / "bg"
    folder.mkdir()
    stack = [numbered_frame(3) for _ in range(4)]
    stack[1][:, :10] = 0  # two of four frames disturbed in different places
    stack[2][:, 50:] = 255
    for k, f in enumerate(stack):
        cv2.imwrite(str(folder / f"{k}.png"), f[..., ::-1])
    # Four frames: the mean of the two middle values, which are the undisturbed ones here.
    assert np.array_equal(median_plate(folder), img)
    with pytest.raises(ValueError, match="max_frames: expected an integer >= 1, got 0"):
        median_plate(folder, max_frames=0)


# ------------------------------------------------------------------ bad input
def test_missing_corrupt_and_empty_files_name_the_file(tmp_path):
    with pytest.raises(DatasetError, match=r"nope.mp4: not found"):
        open_sequence(tmp_path / "nope.mp4")
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, np.uint8).tobytes())
    with pytest.raises(DatasetError, match=r"bad.mp4: not a readable video"):
        open_sequence(bad)
    empty = tmp_path / "empty.avi"
    empty.write_bytes(b"")
    with pytest.raises(DatasetError, match=r"empty.avi: empty file"):
        open_sequence(empty)
    # The first frame is decoded at open: a file whose first picture is garbage (its JPEG
    # data zeroed after the chunk header) is caught there.
    import av

    good = write_video(tmp_path / "g.avi", [numbered_frame(i) for i in range(6)], "mjpeg")
    with av.open(str(good)) as c:
        first = c.streams.video[0].index_entries[0]
        start, end = first.pos + 8, first.pos + first.size
    data = bytearray(good.read_bytes())
    data[start:end] = bytes(end - start)
    broken = tmp_path / "broken.avi"
    broken.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=r"broken.avi: cannot decode frame 0 \(corrupt video"):
        open_sequence(broken)


def test_bad_folders_name_the_folder_or_file(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DatasetError, match=r"empty: no frame images in the folder"):
        open_sequence(empty)
    other = tmp_path / "other"
    other.mkdir()
    (other / "take1.mov.txt").write_text("x")
    with pytest.raises(DatasetError, match=r"other: no frame images .*it holds take1.mov.txt"):
        open_sequence(other)
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    cv2.imwrite(str(mixed / "f1.png"), numbered_frame(0))
    cv2.imwrite(str(mixed / "f2.png"), numbered_frame(0)[:40])
    with pytest.raises(DatasetError, match=r"f2.png: expected 64x48 like f1.png, got 64x40"):
        open_sequence(mixed)
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    cv2.imwrite(str(corrupt / "f1.png"), numbered_frame(0))
    (corrupt / "f2.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(40))
    with pytest.raises(DatasetError, match=r"f2.png: not a readable image"):
        open_sequence(corrupt)
    ok, buf = cv2.imencode(".jpg", numbered_frame(0))
    (corrupt / "f2.png").unlink()
    (corrupt / "f3.jpg").write_bytes(buf.tobytes()[:-20])  # cut short, header whole
    # found when the folder is opened (the sizes are read from every header, and a JPEG
    # without its end-of-image marker is refused there)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(DatasetError, match="f3.jpg: truncated"):
            open_sequence(corrupt)


def test_bad_indices(clip):
    with open_sequence(clip) as seq:
        with pytest.raises(
            ValueError, match=r"index: expected a frame of .*clip.* in 0..29, got 30"
        ):
            seq.read(30)
        with pytest.raises(ValueError, match=r"indices: expected a frame of .* in 0..29, got -1"):
            list(seq.frames([0, -1]))
        with pytest.raises(TypeError, match="index: expected an integer frame index"):
            seq.read(1.0)
