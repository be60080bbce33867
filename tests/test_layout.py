"""The package's layout shows the pipeline: sub-packages by stage and layer, a lower layer never imports a higher
one, no import cycle, no module importing another's private names, and no ``sys.path`` edits in the experiments
or the tests."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "torchpose"
#: What each sub-package may import besides itself: the layers of the pipeline, lowest first. Model building
#: and detection are peers (neither imports the other); the evaluation tools stand beside the pipeline.
APP = "app"  # tracker, batch, runtime, cli, tune, bench and the package's __init__: the application on top
DEPENDS = {
    "core": set(),
    "io": {"core"},
    "ops": {"core", "io"},
    "model": {"core", "io", "ops"},
    "stage1": {"core", "io", "ops", "model"},
    "stage2": {"core", "io", "ops", "model"},
    "temporal": {"core", "io", "ops", "model", "stage2"},
    "eval": {"core", "io", "ops"},
    "train": {"core", "io", "ops", "model", "stage2", "eval"},
}
APP_MODULES = ("tracker", "batch", "runtime", "bench", "cli", "api", "tune", "__init__")


def _module_name(path: Path) -> str:
    if not path.is_relative_to(ROOT):
        return path.stem
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules(root: Path = PACKAGE) -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(root.rglob("*.py"))}


def _imports(path: Path, modules: dict[str, Path]) -> list[tuple[str, str, int]]:
    """``(imported module, imported name or "", line)`` for every import of a torchpose module in ``path``
    (module level and inside functions alike)."""
    name = _module_name(path)
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(a.name, "", node.lineno) for a in node.names if a.name.split(".")[0] == "torchpose"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "torchpose":
                continue
            for a in node.names:
                sub = f"{mod}.{a.name}"
                out.append((sub, "", node.lineno) if sub in modules else (mod, a.name, node.lineno))
    return out


def _layer(module: str) -> str:
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else "__init__"
    if top in DEPENDS:
        return top
    if top in APP_MODULES:
        return APP
    raise AssertionError(f"{module} is in no layer of tests/test_layout.py: add its sub-package to DEPENDS")


def _layer_violations(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for m, targets in graph.items():
        lm = _layer(m)
        for t in targets:
            lt = _layer(t)
            if lm != APP and lt != lm and (lt == APP or lt not in DEPENDS[lm]):
                bad.append(f"{m} imports {t}")
    return sorted(bad)


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {m: {t for t, _, _ in _imports(p, modules) if t in modules and t != m} for m, p in modules.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_sub_packages_are_the_stages():
    subs = sorted(p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file())
    assert subs == ["bench", "core", "eval", "io", "model", "ops", "stage1", "stage2", "temporal", "train"]
    flat = sorted(p.stem for p in PACKAGE.glob("*.py"))
    assert flat == ["__init__", "api", "batch", "cli", "runtime", "tracker", "tune"]
    for sub in subs:  # every sub-package says what it is
        doc = ast.get_docstring(ast.parse((PACKAGE / sub / "__init__.py").read_text()))
        assert doc and len(doc) > 40, sub


def test_no_import_cycle():
    assert _cycles(_graph()) == []


def test_the_cycle_check_can_fail():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_a_lower_layer_never_imports_a_higher_one():
    assert _layer_violations(_graph()) == []


def test_the_layer_check_can_fail():
    graph = {
        "torchpose.stage2.detect": {"torchpose.stage1.build"},
        "torchpose.core.body": {"torchpose.io.poses"},
        "torchpose.tracker": {"torchpose.stage1.build"},
        "torchpose.temporal.priors": {"torchpose.stage2.detect"},
    }
    assert _layer_violations(graph) == [
        "torchpose.core.body imports torchpose.io.poses",
        "torchpose.stage2.detect imports torchpose.stage1.build",
    ]


def _private_imports(path: Path, modules: dict[str, Path]) -> list[str]:
    where = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path.name
    out = []
    for mod, name, line in _imports(path, modules):
        leaf = name or mod.rsplit(".", 1)[-1]
        if leaf.startswith("_") and not leaf.startswith("__"):
            out.append(f"{where}:{line} imports {mod}{'.' + name if name else ''}")
    return out


@pytest.mark.parametrize("folder", ["torchpose", "experiments"])
def test_no_module_imports_a_private_name_of_another(folder):
    modules = _modules()
    bad = [b for path in sorted((ROOT / folder).rglob("*.py")) for b in _private_imports(path, modules)]
    assert bad == []


def test_the_private_name_check_can_fail(tmp_path):
    f = tmp_path / "probe.py"
    f.write_text("from torchpose.ops.conv import _good_size\nfrom torchpose.ops import conv\n")
    assert [b.split(" imports ")[1] for b in _private_imports(f, _modules())] == ["torchpose.ops.conv._good_size"]


def _sys_path_edits(path: Path) -> list[int]:
    """Lines of ``path`` that change ``sys.path`` (``insert``/``append``/``extend``, or an assignment to it or to
    a slice of it)."""

    def is_sys_path(n):
        return (
            isinstance(n, ast.Attribute) and n.attr == "path" and isinstance(n.value, ast.Name) and n.value.id == "sys"
        )

    lines = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Attribute) and node.attr in ("insert", "append", "extend") and is_sys_path(node.value):
            lines.append(node.lineno)
        elif isinstance(node, ast.Assign | ast.AugAssign):
            for t in node.targets if isinstance(node, ast.Assign) else [node.target]:
                if is_sys_path(t) or (isinstance(t, ast.Subscript) and is_sys_path(t.value)):
                    lines.append(node.lineno)
    return sorted(lines)


@pytest.mark.parametrize("folder", ["experiments", "tests"])
def test_no_sys_path_edits(folder):
    bad = [f"{p.relative_to(ROOT)}:{n}" for p in sorted((ROOT / folder).rglob("*.py")) for n in _sys_path_edits(p)]
    assert bad == []


def test_the_sys_path_check_can_fail(tmp_path):
    f = tmp_path / "probe.py"
    f.write_text("import sys\nsys.path.insert(0, 'x')\nsys.path[:0] = ['y']\nsys.path += ['z']\n")
    assert _sys_path_edits(f) == [2, 3, 4]
