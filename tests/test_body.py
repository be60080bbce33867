import pytest
import torch

from torchpose.core.body import PARTNER, PARTS, TRUTH_PARTS, Body, Tree, part_type
from torchpose.core.config import BodyConfig
from torchpose.core.errors import ConfigError
from torchpose.core.types import Rects


def test_sizes_from_height_and_overrides():
    b = Body.from_height(100.0)
    assert b.length.shape == (10,) and b.width.shape == (10,)
    assert b.size("torso") == pytest.approx((30.0, 15.0))
    assert b.size("upper_leg_1") == b.size("upper_leg_2")
    b2 = Body.from_height(100.0, sizes={"torso": {"length": 40}})
    assert b2.size("torso")[0] == 40.0 and b2.size("head") == b.size("head")
    # doubling the height doubles every size
    torch.testing.assert_close(Body.from_height(200.0).length, 2 * b.length)


@pytest.mark.parametrize("bad", [0.0, -5.0])
def test_bad_height(bad):
    with pytest.raises(ConfigError):
        Body.from_height(bad)


def test_bad_sizes():
    with pytest.raises(ConfigError):
        Body.from_height(100, sizes={"torso": {"length": -1}})
    with pytest.raises(ConfigError):
        Body.from_height(100, sizes={"tail": {"length": 3}})


def test_trees_from_config():
    b = Body.from_config(BodyConfig())
    sty, single = b.trees["stylised"], b.trees["single"]
    assert sty.root == PARTS.index("torso") and single.root == PARTS.index("torso")
    assert len(sty.nodes) == 8 and len(single.nodes) == 6
    # parents come before children
    for tree in (sty, single):
        for n, p in zip(tree.nodes, tree.parent):
            assert p == -1 or tree.nodes.index(p) < tree.nodes.index(n)
    assert set(sty.children(PARTS.index("torso"))) == {
        PARTS.index(n) for n in ("head", "upper_arm_1", "upper_leg_1", "upper_leg_2")
    }
    assert PARTS.index("upper_arm_2") not in single.nodes


def test_bad_trees():
    with pytest.raises(ConfigError):
        Tree.from_edges([("head", "torso"), ("head", "upper_arm_1")])
    with pytest.raises(ConfigError):
        Tree.from_edges([("neck", "torso")])
    with pytest.raises(ConfigError):
        Tree.from_edges([("head", "torso"), ("lower_arm_1", "upper_arm_1")])


def test_names_and_partners():
    assert [part_type(p) for p in PARTS][:4] == ["torso", "head", "upper_arm", "lower_arm"]
    assert TRUTH_PARTS[2] == "upper_arm_left" and TRUTH_PARTS[4] == "upper_arm_right"
    assert all(PARTNER[PARTNER[i]] == i for i in range(10))
    assert all(part_type(PARTS[i]) == part_type(PARTS[PARTNER[i]]) for i in range(10))


def test_joint_on_parent():
    b = Body.from_height(100.0)
    torso = Rects.from_ends(torch.tensor([[50.0, 20.0], [50.0, 50.0]]), 15.0)
    hip = b.joint(torso, PARTS.index("upper_leg_1"))
    neck = b.joint(torso, PARTS.index("head"))
    torch.testing.assert_close(hip, torch.tensor([50.0, 50.0]))
    torch.testing.assert_close(neck, torch.tensor([50.0, 20.0]))
