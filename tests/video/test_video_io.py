"""Video I/O: frames in and out, frame rate, size, audio, image folders, atomic writes."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from tests.helpers import SHARED_DATA
from vizcraft.video import FrameSource, VideoError, parse_frame_range, write_video
from vizcraft.video.io import VideoInfo, encode_segment, join_segments

SHARED_VIDEO = SHARED_DATA / "video"


def _frames(n, w=160, h=96):
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), (0, 0), 3)
    return [np.roll(base, 3 * i, axis=1) for i in range(n)]


def _clip_with_audio(path: Path, n=24, fps=12, w=160, h=96):
    """A test clip with a 440 Hz AAC track, made with PyAV."""
    with av.open(str(path), "w") as out:
        vs = out.add_stream("libx264", rate=fps)
        vs.width, vs.height, vs.pix_fmt = w, h, "yuv420p"
        aus = out.add_stream("aac", rate=44100)
        for f in _frames(n, w, h):
            for p in vs.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                out.mux(p)
        for p in vs.encode():
            out.mux(p)
        t = np.arange(int(44100 * n / fps)) / 44100
        samples = (0.3 * np.sin(2 * np.pi * 440 * t)).astype(np.float32)[None]
        for s in range(0, samples.shape[1], 1024):
            fr = av.AudioFrame.from_ndarray(np.ascontiguousarray(samples[:, s:s + 1024]), format="fltp", layout="mono")
            fr.sample_rate = 44100
            for p in aus.encode(fr):
                out.mux(p)
        for p in aus.encode():
            out.mux(p)


def test_write_and_read_back(tmp_path):
    frames = _frames(20)
    info = VideoInfo(tmp_path / "x", Fraction(25), 160, 96, 20, False, "video")
    write_video(tmp_path / "a.mp4", iter(frames), info)
    src = FrameSource(tmp_path / "a.mp4")
    assert (src.info.width, src.info.height, len(src), src.info.fps) == (160, 96, 20, 25)
    back = [f for _, f in src.frames()]
    assert len(back) == 20
    assert np.mean([np.abs(a.astype(int) - b.astype(int)).mean() for a, b in zip(frames, back)]) < 3
    assert np.array_equal(src.read(7), back[7])
    assert [i for i, _ in src.frames([3, 1, 3])] == [1, 3]


def test_odd_sizes_keep_their_size(tmp_path):
    frames = _frames(5, 161, 95)
    info = VideoInfo(tmp_path / "x", Fraction(30000, 1001), 161, 95, 5, False, "video")
    write_video(tmp_path / "odd.mp4", frames, info)
    src = FrameSource(tmp_path / "odd.mp4")
    assert (src.info.width, src.info.height, src.info.fps) == (161, 95, Fraction(30000, 1001))


def test_audio_is_kept_and_cut_with_the_frames(tmp_path):
    _clip_with_audio(tmp_path / "in.mp4")
    src = FrameSource(tmp_path / "in.mp4")
    assert src.info.has_audio and len(src) == 24
    rng = parse_frame_range("6:18", len(src))
    write_video(tmp_path / "out.mp4", (f for _, f in src.frames(rng)), src.info, audio_from=src,
                frame_range=rng)
    with av.open(str(tmp_path / "out.mp4")) as c:
        assert c.streams.video[0].frames == 12
        audio = c.streams.audio[0]
        dur = sum(float(p.duration * audio.time_base) for p in c.demux(audio) if p.duration)
    assert dur == pytest.approx(1.0, abs=0.1)        # 12 frames at 12 fps


def _timestamps(path):
    """Every video packet's presentation time and every audio packet's (time, bytes), in
    seconds, and the video's frame count and duration."""
    with av.open(str(path)) as c:
        v, a = c.streams.video[0], c.streams.audio[0]
        video = sorted(float(p.pts * v.time_base) for p in c.demux(v) if p.dts is not None)
        c.seek(0)
        audio = [(float(p.pts * a.time_base), bytes(p)) for p in c.demux(a) if p.dts is not None]
        return video, audio, v.frames, float(v.duration * v.time_base)


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(float) - b.astype(float)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


def test_pieces_encoded_apart_join_into_the_clip_written_whole(tmp_path):
    _clip_with_audio(tmp_path / "in.mp4")
    src = FrameSource(tmp_path / "in.mp4")
    rng = parse_frame_range("2:21", len(src))
    frames = [f for _, f in src.frames(rng)]
    bounds = [0, 8, 16, 18, 19]                 # the short last pieces have fewer B-frames
    for crf in (18, 0):
        write_video(tmp_path / f"whole{crf}.mp4", frames, src.info, audio_from=src, frame_range=rng, crf=crf)
        pieces = [(a, encode_segment(frames[a:b], src.info, crf)) for a, b in zip(bounds, bounds[1:])]
        done = []
        join_segments(tmp_path / f"joined{crf}.mp4", iter(pieces), src.info, audio_from=src, frame_range=rng,
                      progress=lambda d, t: done.append((d, t)))
        assert done[-1] == (19, 19)
        assert _timestamps(tmp_path / f"joined{crf}.mp4") == _timestamps(tmp_path / f"whole{crf}.mp4")
        whole = [f for _, f in FrameSource(tmp_path / f"whole{crf}.mp4").frames()]
        joined = [f for _, f in FrameSource(tmp_path / f"joined{crf}.mp4").frames()]
        assert len(joined) == 19
        if crf:     # each piece's stream starts afresh: the encoder rounds its frames otherwise
            assert min(_psnr(a, b) for a, b in zip(whole, joined)) > 40
        else:       # lossless: the same frames
            assert all(np.array_equal(a, b) for a, b in zip(whole, joined))
    other = VideoInfo(tmp_path / "x", src.info.fps, 96, 64, 1, False, "video")
    with pytest.raises(VideoError, match="frame 8 was encoded with other settings"):
        join_segments(tmp_path / "bad.mp4", [pieces[0], (8, encode_segment(_frames(2, 96, 64), other))], src.info)
    with pytest.raises(VideoError, match="frame 4 overlaps"):
        join_segments(tmp_path / "bad.mp4", [pieces[0], (4, pieces[1][1])], src.info)
    assert not (tmp_path / "bad.mp4").exists()


def _keyframed_clip(path: Path, open_gop: bool, n=40) -> list[np.ndarray]:
    """A clip with a keyframe every 8 frames and B-frames (closed or open GOPs); its frames."""
    frames = _frames(n)
    with av.open(str(path), "w") as out:
        vs = out.add_stream("libx264", rate=12)
        vs.width, vs.height, vs.pix_fmt = 160, 96, "yuv420p"
        vs.options = {"g": "8", "bf": "3"} | ({"x264-params": "open-gop=1"} if open_gop else {})
        for f in frames:
            for p in vs.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                out.mux(p)
        for p in vs.encode():
            out.mux(p)
    return frames


@pytest.mark.parametrize("open_gop", [False, True], ids=["closed-gops", "open-gops"])
def test_frames_decode_from_the_keyframe_before_them(tmp_path, open_gop):
    _keyframed_clip(tmp_path / "k.mp4", open_gop)
    src = FrameSource(tmp_path / "k.mp4")
    assert src.timeline().keyframes == [0, 8, 16, 24, 32]
    everything = [f for _, f in src._decode(list(range(40)), None, 0)]      # from the start
    assert [i for i, _ in src._decode([20], src.timeline(), 16)] == [20]     # the seek lands on frame 16
    for wanted in ([3], [8, 9], [9, 20], [17, 39], [31], list(range(5, 40, 7))):
        got = list(src.frames(wanted))
        assert [i for i, _ in got] == wanted
        assert all(np.array_equal(f, everything[i]) for i, f in got)


@pytest.mark.skipif(not (SHARED_VIDEO / "romp_sample_video2.mp4").is_file(), reason="shared video absent")
def test_a_real_clip_seeks_to_the_exact_frame():
    src = FrameSource(SHARED_VIDEO / "romp_sample_video2.mp4")
    assert src.timeline().keyframes == [0, 81, 275]     # B-frames, keyframes where the scene changes
    from_start = dict(src._decode([81, 83], None, 0))
    got = dict(src.frames([81, 83]))
    assert got.keys() == from_start.keys() and all(np.array_equal(got[i], from_start[i]) for i in got)


def test_image_folder_source(tmp_path):
    for i, f in enumerate(_frames(4)):
        cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), f[..., ::-1])
    src = FrameSource(tmp_path, fps=10)
    assert src.info.kind == "images" and len(src) == 4 and src.info.fps == 10
    assert np.array_equal(src.read(2), _frames(4)[2])
    cv2.imwrite(str(tmp_path / "f999.png"), np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(VideoError, match="f999.png: frame 4 is 10x10"):
        list(FrameSource(tmp_path).frames())


def test_bad_inputs_are_named(tmp_path):
    with pytest.raises(VideoError, match="nope.mp4: no such file"):
        FrameSource(tmp_path / "nope.mp4")
    (tmp_path / "junk.mp4").write_bytes(b"\x00" * 100)
    with pytest.raises(VideoError, match="junk.mp4: cannot read the video"):
        FrameSource(tmp_path / "junk.mp4")
    (tmp_path / "empty").mkdir()
    with pytest.raises(VideoError, match="no images"):
        FrameSource(tmp_path / "empty")
    with pytest.raises(VideoError, match="frames 0..9"):
        parse_frame_range("5:20", 10)
    assert parse_frame_range("3:", 10) == range(3, 10) and parse_frame_range(None, 4) == range(4)


def test_interrupted_write_keeps_the_old_file(tmp_path):
    target = tmp_path / "keep.mp4"
    target.write_bytes(b"old")
    info = VideoInfo(tmp_path / "x", Fraction(25), 160, 96, 5, False, "video")

    def broken():
        yield _frames(1)[0]
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_video(target, broken(), info)
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["keep.mp4"]
    with pytest.raises(VideoError, match="frame 0 is"):
        write_video(target, [np.zeros((10, 10, 3), np.uint8)], info)
    assert target.read_bytes() == b"old"


@pytest.mark.skipif(not (SHARED_VIDEO / "romp_sample_video2.mp4").is_file(), reason="shared video absent")
def test_real_clip_keeps_fps_size_and_audio(tmp_path):
    src = FrameSource(SHARED_VIDEO / "romp_sample_video2.mp4")
    rng = parse_frame_range("0:15", len(src))
    write_video(tmp_path / "r.mp4", (f for _, f in src.frames(rng)), src.info, audio_from=src, frame_range=rng)
    out = FrameSource(tmp_path / "r.mp4")
    assert (out.info.width, out.info.height, out.info.fps, len(out)) == (1920, 1080, src.info.fps, 15)
    assert out.info.has_audio


def _encoded(path: Path, pix_fmt: str, color_range, n=4, w=160, h=96) -> Path:
    """A clip in ``pix_fmt`` at ``color_range`` (a ColorRange), made with PyAV."""
    from av.video.reformatter import ColorRange

    with av.open(str(path), "w") as out:
        vs = out.add_stream("libx264", rate=12)
        vs.width, vs.height, vs.pix_fmt = w, h, pix_fmt
        vs.codec_context.color_range = color_range
        for f in _frames(n, w, h):
            frame = av.VideoFrame.from_ndarray(f, format="rgb24").reformat(format=pix_fmt, dst_color_range=color_range)
            for p in vs.encode(frame):
                out.mux(p)
        for p in vs.encode():
            out.mux(p)
    assert color_range in (ColorRange.MPEG, ColorRange.JPEG)
    return path


def test_the_inputs_pixel_format_and_colour_range_are_kept(tmp_path):
    from av.video.reformatter import ColorRange

    for fmt, rng, want in (("yuv444p", ColorRange.JPEG, ("yuv444p", "pc")),
                           ("yuv420p", ColorRange.JPEG, ("yuv420p", "pc")),
                           ("yuv422p", ColorRange.MPEG, ("yuv422p", None))):
        src = FrameSource(_encoded(tmp_path / f"in_{fmt}.mp4", fmt, rng))
        # FFmpeg's decoder names full range in the format too: yuvj444p is yuv444p at "pc"
        assert (src.info.pix_fmt.replace("yuvj", "yuv"), src.info.color_range) == (fmt, want[1])
        out = write_video(tmp_path / f"out_{fmt}.mp4", (f for _, f in src.frames()), src.info)
        back = FrameSource(out)
        assert (back.info.pix_fmt.replace("yuvj", "yuv"), back.info.color_range) == want
        # full range decoded and encoded again: the pixels stay where they were
        a = np.array([f for _, f in src.frames()], float)
        b = np.array([f for _, f in back.frames()], float)
        assert 10 * np.log10(255 ** 2 / np.mean((a - b) ** 2)) > 40


def test_crf_sets_the_quality_and_is_checked(tmp_path):
    info = VideoInfo(tmp_path / "x.mp4", Fraction(12), 160, 96, 6, False, "video")
    fine = write_video(tmp_path / "fine.mp4", _frames(6), info, crf=10)
    coarse = write_video(tmp_path / "coarse.mp4", _frames(6), info, crf=35)
    assert coarse.stat().st_size < 0.5 * fine.stat().st_size
    with pytest.raises(VideoError, match="crf 52"):
        write_video(tmp_path / "bad.mp4", _frames(2), info, crf=52)
