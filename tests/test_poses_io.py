import json

import pytest
import torch

from torchpose.core.body import PARTS, TRUTH_PARTS
from torchpose.core.errors import InputError
from torchpose.core.types import Rects, Track
from torchpose.io.poses import FORMAT, PosesFile, read_poses, write_poses


def _track(T=3):
    g = torch.Generator().manual_seed(1)
    ends = torch.rand(T, 10, 2, 2, generator=g) * 200
    rects = Rects.from_ends(ends, torch.rand(T, 10, generator=g) * 20 + 1)
    present = torch.rand(T, 10, generator=g) > 0.3
    return Track(rects, torch.rand(T, 10, generator=g), present, torch.arange(T) * 2)


def test_schema_exact(tmp_path):
    t = _track()
    write_poses(tmp_path / "p.json", PosesFile(t, "in.mp4", 640, 480, 29.97))
    d = json.loads((tmp_path / "p.json").read_text())
    assert d["format"] == FORMAT and d["source"] == "in.mp4" and (d["width"], d["height"]) == (640, 480)
    assert d["parts"] == list(PARTS) and len(d["frames"]) == 3 and d["frames"][1]["index"] == 2
    for f, fr in enumerate(d["frames"]):
        assert list(fr["parts"]) == list(PARTS)
        for p, name in enumerate(PARTS):
            v = fr["parts"][name]
            assert (v is None) == (not t.present[f, p])
            if v is not None:
                assert set(v) == {"ends", "width", "center", "angle", "length", "score"}
                torch.testing.assert_close(torch.tensor(v["ends"]), t.rects.ends()[f, p], atol=2e-3, rtol=0)


def test_roundtrip_and_truth_names(tmp_path):
    t = _track()
    write_poses(tmp_path / "t.json", PosesFile(t, "x", 10, 10, 25, truth=True))
    assert json.loads((tmp_path / "t.json").read_text())["parts"] == list(TRUTH_PARTS)
    back = read_poses(tmp_path / "t.json")
    assert back.truth and back.track.present.equal(t.present) and back.track.index.equal(t.index)
    m = t.present
    torch.testing.assert_close(back.track.rects.ends()[m], t.rects.ends()[m], atol=2e-3, rtol=0)
    torch.testing.assert_close(back.track.rects.width[m], t.rects.width[m], atol=2e-3, rtol=0)


def test_non_finite_refused_and_nothing_left(tmp_path):
    t = _track()
    t.rects.center[0, 0, 0] = float("nan")
    t.present[0, 0] = True
    with pytest.raises(ValueError):
        write_poses(tmp_path / "p.json", PosesFile(t))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "text", ["", "{", json.dumps({"format": "other"}), json.dumps({"format": FORMAT, "parts": ["a"], "frames": []})]
)
def test_bad_files(tmp_path, text):
    p = tmp_path / "bad.json"
    p.write_text(text)
    with pytest.raises(InputError):
        read_poses(p)
    with pytest.raises(InputError):
        read_poses(tmp_path / "missing.json")


def test_atomic_writes_give_a_new_files_permissions(tmp_path):
    """The temporary file of an atomic write is private (0o600); the file it becomes has the mode open() would
    give a new file (0o666 less the umask), so outputs are readable on a shared machine."""
    import os

    from torchpose.io.atomic import write_text

    umask = os.umask(0o022)
    try:
        write_text(tmp_path / "a.json", "{}")
        plain = tmp_path / "b.json"
        plain.write_text("{}")
    finally:
        os.umask(umask)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == plain.stat().st_mode & 0o777 == 0o644
