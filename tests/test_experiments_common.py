"""experiments/common.py: the model-building cache key (config and code version), publishing results tables into
docs (markers, provenance line, atomic files), and the benchmark script's rows."""

import csv
import os

import pytest

from experiments import benchmark, common
from experiments.common import (
    cache_key,
    code_version,
    doc_path,
    markdown_table,
    provenance,
    publish,
    publish_text,
    replace_section,
    track_config,
)


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


@pytest.fixture
def clip_file(tmp_path):
    f = tmp_path / "clip.mp4"
    f.write_bytes(b"not really a video")
    return f


def test_code_version_is_a_stable_hash_of_the_code():
    v = code_version()
    assert v == code_version() and len(v) == 16 and int(v, 16) >= 0


def test_cache_key_follows_the_code_version(clip_file, monkeypatch):
    cfg = track_config()
    key = cache_key(clip_file, cfg)
    monkeypatch.setattr(common, "code_version", lambda: "0" * 16)
    other = cache_key(clip_file, cfg)
    monkeypatch.setattr(common, "code_version", lambda: "1" * 16)
    assert len({key, other, cache_key(clip_file, cfg)}) == 3


def test_cache_key_follows_stage_1_config_but_not_detection(clip_file):
    key = cache_key(clip_file, track_config())
    assert cache_key(clip_file, track_config()) == key
    assert cache_key(clip_file, track_config(["build.k=2.0"])) != key
    assert cache_key(clip_file, track_config(["body.person_height=100"])) != key
    assert cache_key(clip_file, track_config(["seed=3"])) != key
    assert cache_key(clip_file, track_config(["detect.k=0.3", "variant=single_frame"])) == key
    # a synthetic clip is keyed by its name (its rendered file is temporary)
    assert cache_key(clip_file, track_config(), "synthetic:walk") != cache_key(
        clip_file, track_config(), "synthetic:mixed"
    )


DOC = """# Results

Some prose that stays.

<!-- begin: demo -->
| old | table |
|---|---|
<!-- end: demo -->

More prose.

<!-- begin: other -->
untouched
<!-- end: other -->
"""


def test_publish_writes_tables_and_replaces_the_markers(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHPOSE_DOCS", str(tmp_path / "docs"))
    doc = tmp_path / "docs" / "results.md"
    plain = tmp_path / "docs" / "studies.md"
    readme = tmp_path / "README.md"
    doc.parent.mkdir(parents=True)
    doc.write_text(DOC)
    plain.write_text("# Studies\n\nno markers here\n")
    readme.write_text("intro\n<!-- begin: demo -->\n<!-- end: demo -->\n")
    before = plain.stat().st_mtime_ns
    rows = [{"clip": "a", "overall": 0.5}, {"clip": "b", "overall": None, "error": "no pose"}]
    md = publish(
        "demo",
        rows,
        ["clip", "overall", "unused", "error"],
        command="python -m experiments.demo --x 1",
        docs=("docs/results.md", "docs/studies.md", "README.md", "docs/absent.md"),
        notes="A note.",
    )
    assert md == tmp_path / "docs" / "results" / "demo.md"
    first, *rest = md.read_text().splitlines()
    assert first.startswith("Written by `python -m experiments.demo --x 1` at commit ")
    assert first.endswith(f" on {__import__('datetime').date.today().isoformat()}.")
    table = markdown_table(rows, ["clip", "overall", "error"])
    assert "\n".join(rest).strip() == (table + "\nA note.").strip()
    with open(tmp_path / "docs" / "results" / "demo.csv") as f:
        got = list(csv.DictReader(f))
    assert [list(r) for r in got] == [["clip", "overall", "error"]] * 2  # columns no row has are left out
    assert got[1] == {"clip": "b", "overall": "", "error": "no pose"}
    text = doc.read_text()
    section = text.split("<!-- begin: demo -->\n")[1].split("<!-- end: demo -->")[0]
    assert section == f"\n{first}\n\n{table}\n"  # the provenance line and the table, not the notes
    assert "| old | table |" not in text
    assert text.replace(section, "") == DOC.replace("| old | table |\n|---|---|\n", "")  # the rest as it was
    assert readme.read_text() == f"intro\n<!-- begin: demo -->\n{section}<!-- end: demo -->\n"
    assert plain.read_text() == "# Studies\n\nno markers here\n" and plain.stat().st_mtime_ns == before
    assert not (tmp_path / "docs" / "absent.md").exists()
    assert not list(tmp_path.rglob("*.part*"))  # no temporary file left behind
    mode = (tmp_path / "docs" / "results" / "demo.csv").stat().st_mode & 0o777
    assert mode == 0o666 & ~_umask()  # the permissions of a new file, not mkstemp's 0600


def test_publish_text_and_marker_edge_cases(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHPOSE_DOCS", str(tmp_path / "docs"))
    doc = tmp_path / "docs" / "results.md"
    doc.parent.mkdir(parents=True)
    unclosed = "a\n<!-- begin: s -->\nold\n"
    doc.write_text(unclosed)
    publish_text("s", "**bold** summary\n", command="python -m experiments.x", docs=("docs/results.md",))
    assert doc.read_text() == unclosed  # a begin marker without its end: left alone
    md = (tmp_path / "docs" / "results" / "s.md").read_text()
    assert md.startswith("Written by `python -m experiments.x`") and md.endswith("\n**bold** summary\n")
    # markers must stand on their own lines; indentation around them is allowed
    doc.write_text("x <!-- begin: s --> y\n  <!-- begin: s -->  \nold\n<!-- end: s -->\n")
    assert replace_section(doc, "s", "new")
    assert doc.read_text() == "x <!-- begin: s --> y\n  <!-- begin: s -->  \n\nnew\n\n<!-- end: s -->\n"
    assert not replace_section(tmp_path / "nothing.md", "s", "new")


def test_doc_path_and_provenance(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHPOSE_DOCS", str(tmp_path / "d"))
    assert doc_path("docs/results.md") == tmp_path / "d" / "results.md"
    assert doc_path("README.md") == tmp_path / "README.md"
    monkeypatch.delenv("TORCHPOSE_DOCS")
    assert doc_path("README.md") == common.REPO / "README.md"
    assert common.results_dir() == common.REPO / "docs" / "results"
    line = provenance("python -m experiments.detection --clips synthetic:walk")
    assert line.startswith("Written by `python -m experiments.detection --clips synthetic:walk` at commit ")
    assert common.command_line("detection", ["--clips", "a b"]) == "python -m experiments.detection --clips 'a b'"


def test_benchmark_rows_of_a_bench_row():
    row = {
        "size": [60, 80],
        "device": "cpu",
        "frames": 4,
        "searched": 4,
        "seconds": {
            "build": 8.0,
            "detect": 2.0,
            "track": 10.0,
            "base_build": 16.0,
            "base_detect": 3.0,
            "base_track": 19.0,
        },
        "per_frame": {
            "build": 2.0,
            "detect": 0.5,
            "track": 2.5,
            "base_build": 4.0,
            "base_detect": 0.75,
            "base_track": 4.75,
        },
        "fps": 0.4,
        "base_fps": 4 / 19.0,
        "hot": {},
        "peak_mib": 358.4,
    }
    (out,) = benchmark.table_rows([row])
    assert list(out) == benchmark.KEYS
    assert out["size"] == "60x80" and out["build_ms"] == 2000.0 and out["base_detect_ms"] == 750.0
    assert out["speedup"] == 1.9 and out["fps"] == 0.4 and out["base_fps"] == 0.21 and out["peak_mib"] == 358


@pytest.mark.slow
def test_benchmark_script_publishes_a_tiny_run(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHPOSE_DOCS", str(tmp_path / "docs"))
    benchmark.main(
        [
            "sizes=[[60,80]]",
            "frames=4",
            "repeats=1",
            "device=cpu",
            "warmup=false",
            "threads=1",
            "baseline=false",
            "build.scale_factors=[1.0]",
            "build.num_samples=200",
            "detect.num_samples=200",
        ]
    )
    with open(tmp_path / "docs" / "results" / "benchmark.csv") as f:
        (row,) = list(csv.DictReader(f))
    assert list(row) == benchmark.KEYS and row["size"] == "60x80" and row["frames"] == "4"
    assert float(row["track_ms"]) > 0 and float(row["fps"]) > 0
    md = (tmp_path / "docs" / "results" / "benchmark.md").read_text()
    assert md.startswith("Written by `python -m experiments.benchmark sizes=[[60,80]] frames=4") or md.startswith(
        "Written by `python -m experiments.benchmark 'sizes=[[60,80]]' frames=4"
    )
    assert "speedup " in md and " fps240 " in md
