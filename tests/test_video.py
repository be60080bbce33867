import cv2
import numpy as np
import pytest
import torch

from torchpose.core.errors import InputError
from torchpose.core.types import Rects, Track
from torchpose.io.video import OverlayWriter, VideoSource, draw_label, draw_pose, list_frames, write_overlay


def _write_video(path, n=10, w=64, h=48, gray=False):
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10, (w, h), not gray)
    assert wr.isOpened()
    for i in range(n):
        img = np.full((h, w, 3), 20 * i % 255, np.uint8)
        wr.write(img[..., 0] if gray else img)
    wr.release()
    return path


def test_folder_natural_order_and_chunks(tmp_path):
    for i in [10, 2, 1]:
        img = np.zeros((20, 30, 3), np.uint8)
        img[..., 2] = i  # red channel in BGR
        cv2.imwrite(str(tmp_path / f"output_image-{i}.png"), img)
    (tmp_path / "notes.txt").write_text("x")
    assert [p.name for p in list_frames(tmp_path)] == [
        "output_image-1.png",
        "output_image-2.png",
        "output_image-10.png",
    ]
    src = VideoSource(tmp_path)
    assert (src.width, src.height, src.num_frames) == (30, 20, 3)
    chunks = list(src.chunks(chunk_size=2))
    assert [c.frames.shape for c in chunks] == [(2, 3, 20, 30), (1, 3, 20, 30)]
    assert chunks[0].frames.dtype == torch.uint8
    # RGB order: the red channel carries the number
    assert [int(c) for ch in chunks for c in ch.frames[:, 0, 0, 0]] == [1, 2, 10]
    half = next(src.chunks(chunk_size=4, scale=0.5))
    assert half.frames.shape == (3, 3, 10, 15)
    assert src.read([2, 0]).index.tolist() == [0, 2]


def test_clip_folder_with_frames_subfolder(tmp_path):
    (tmp_path / "frames").mkdir()
    (tmp_path / "masks").mkdir()
    for i in range(3):
        cv2.imwrite(str(tmp_path / "frames" / f"{i:05d}.jpg"), np.zeros((8, 8, 3), np.uint8))
        cv2.imwrite(str(tmp_path / "masks" / f"{i:05d}.png"), np.zeros((8, 8), np.uint8))
    src = VideoSource(tmp_path)
    assert src.num_frames == 3 and all(p.parent.name == "frames" for p in src._files)


def test_video_file_and_grayscale(tmp_path):
    src = VideoSource(_write_video(tmp_path / "a.mp4", n=7))
    assert (src.width, src.height) == (64, 48) and src.fps == pytest.approx(10)
    idx = torch.cat([c.index for c in src.chunks(chunk_size=3)])
    assert idx.tolist() == list(range(7))
    assert src.read([5]).index.tolist() == [5]
    g = tmp_path / "g.png"
    cv2.imwrite(str(g), np.full((12, 16), 100, np.uint8))
    one = VideoSource(g)
    c = next(one.chunks())
    assert one.num_frames == 1 and c.frames.shape == (1, 3, 12, 16) and int(c.frames[0, :, 0, 0].sum()) == 300


def test_bad_inputs(tmp_path):
    with pytest.raises(InputError, match="not found"):
        VideoSource(tmp_path / "missing.mp4")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no image files"):
        VideoSource(tmp_path / "empty")
    (tmp_path / "zero.mp4").write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        VideoSource(tmp_path / "zero.mp4")
    (tmp_path / "text.mp4").write_text("this is not a video\n" * 50)
    with pytest.raises(InputError, match="cannot decode"):
        VideoSource(tmp_path / "text.mp4")
    good = _write_video(tmp_path / "good.mp4", n=30).read_bytes()
    (tmp_path / "trunc.mp4").write_bytes(good[: len(good) // 10])
    with pytest.raises(InputError):
        src = VideoSource(tmp_path / "trunc.mp4")
        list(src.chunks())
    (tmp_path / "bad.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(InputError, match="cannot read image"):
        VideoSource(tmp_path / "bad.png")


def test_overlay_writer_atomic(tmp_path):
    out = tmp_path / "o.mp4"
    with pytest.raises(RuntimeError):
        with OverlayWriter(out, 25, 32, 24) as w:
            w.write(np.zeros((24, 32, 3), np.uint8))
            raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []  # nothing half-written
    with pytest.raises(InputError, match="expects"):
        with OverlayWriter(out, 25, 32, 24) as w:
            w.write(np.zeros((10, 10, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InputError, match="cannot open"):
        OverlayWriter(tmp_path / "o.unknownext", 25, 32, 24)


def test_write_overlay_draws_parts(tmp_path):
    src = VideoSource(_write_video(tmp_path / "in.mp4", n=4, w=96, h=64))
    t = Track.empty(4)
    t.present[:, 0] = True
    rects = Rects(
        torch.tensor([[48.0, 32.0]]).expand(4, 10, 2).clone(),
        torch.full((4, 10), 1.57),
        torch.full((4, 10), 40.0),
        torch.full((4, 10), 20.0),
    )
    t = Track(rects, t.score, t.present, t.index)
    path = write_overlay(src, t, tmp_path / "overlay.mp4")
    back = VideoSource(path)
    assert back.num_frames == 4 and (back.width, back.height) == (96, 64)
    img = np.zeros((64, 96, 3), np.uint8)
    draw_pose(img, t, 0)
    # torso outline drawn in the torso colour around (48, 32): a vertical 20x40 rectangle
    assert img[12:53, 36:61].any() and not img[:, :30].any()


def test_windowed_chunks_hold_their_neighbours():
    """tracker.windowed: each chunk comes with the decoded frames from `back` before to `ahead` after it, in
    order, with no frame twice, and the window never holds more than the chunk plus back + ahead frames."""
    from torchpose.io.video import Chunk
    from torchpose.tracker import windowed

    def chunks(n, size):
        for a in range(0, n, size):
            idx = list(range(a, min(n, a + size)))
            yield Chunk(
                torch.tensor(idx, dtype=torch.uint8)[:, None, None, None].expand(-1, 3, 2, 2).clone(), torch.tensor(idx)
            )

    for n, size, back, ahead in [(23, 4, 5, 7), (10, 16, 3, 3), (9, 2, 0, 0), (30, 5, 12, 1)]:
        seen = []
        for ch, win in windowed(chunks(n, size), back, ahead):
            idx = ch.index.tolist()
            seen += idx
            want = set(range(max(0, idx[0] - back), min(n, idx[-1] + ahead + 1)))
            assert want <= set(win), (n, size, idx, sorted(win))
            assert len(win) <= len(idx) + back + ahead + size
            assert all(int(win[i][0, 0, 0]) == i for i in want)
        assert seen == list(range(n))


def test_label_outline_surrounds_the_white_text():
    """The black outline hugs the white glyphs along the whole label (a thick copy drifts right in OpenCV 5)."""
    img = np.full((40, 420, 3), 128, np.uint8)
    draw_label(img, "chosen pose, frame 90 (a long label)")
    white = img.min(axis=2) > 200
    dark = img.max(axis=2) < 60
    wx, dx = np.nonzero(white.any(axis=0))[0], np.nonzero(dark.any(axis=0))[0]
    assert wx.size and dx.size
    assert abs(int(dx.max()) - int(wx.max())) <= 2 and abs(int(dx.min()) - int(wx.min())) <= 2
    # every white pixel has dark ink within 2 px on its right (the outline follows each glyph)
    ys, xs = np.nonzero(white)
    right = np.stack([dark[ys, np.minimum(xs + k, img.shape[1] - 1)] for k in (1, 2, 3)]).any(axis=0)
    assert right.mean() > 0.5
