"""The public API (torchpose/api.py): every name is documented with its shapes, and README's example runs and
trains (the tree's loss falls)."""

import inspect
import re
from pathlib import Path

import pytest

import torchpose.api as api

README = Path(__file__).resolve().parents[1] / "README.md"


def test_every_public_name_exists_and_is_documented():
    assert len(api.__all__) == len(set(api.__all__))
    for name in api.__all__:
        obj = getattr(api, name)
        if inspect.isfunction(obj) or inspect.isclass(obj):
            doc = inspect.getdoc(obj) or ""
            assert len(doc) > 40, f"{name} has no docstring"
    # the functions on tensors say their shapes
    for name in (
        "part_potentials",
        "candidates_from_potentials",
        "log_partition",
        "motion_log_potential",
        "potential_at",
        "detect_unary",
        "chamfer_cost",
        "part_targets",
        "upward_messages",
    ):
        assert re.search(r"\(\w+, ", inspect.getdoc(getattr(api, name))), f"{name}: no shapes in its docstring"


def _example() -> str:
    text = README.read_text()
    m = re.search(r"<!-- api-example -->\n```python\n(.*?)```", text, re.S)
    assert m, "README has no <!-- api-example --> block"
    return m.group(1)


@pytest.mark.slow
def test_readme_example_runs_and_the_tree_loss_falls(capsys):
    code = _example()
    ns: dict = {}
    exec(compile(code, "README.md:api-example", "exec"), ns)
    out = capsys.readouterr().out
    m = re.search(r"-log p\(correct\): (\S+) -> (\S+) on (\d+) frames; potentials \(4, 6, 12, 60, 80\)", out)
    assert m, out
    first, last, used = float(m.group(1)), float(m.group(2)), int(m.group(3))
    assert used > 0 and last < first, out
