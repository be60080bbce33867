"""``retain_freed_memory``: glibc keeps freed large blocks, so a new array of the same size reuses its pages
(no page faults); applied by ``Tracker`` and the CLI unless the config turns it off. Each case runs in a fresh
interpreter, since the setting is process-wide and cannot be undone."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from torchpose import runtime

pytestmark = [
    pytest.mark.skipif(runtime._glibc() is None, reason="glibc's mallopt only (Linux)"),
    pytest.mark.slow,
]  # subprocesses of 128 MiB fills: make test-fast skips them

# Allocates, fills and frees a 128 MiB array 12 times after `setup`; prints the minor page faults of each fill
# after the first (a fresh mmap'd block faults on every 4 KiB page: 32768 per fill; a retained one none, once
# the small allocations in between have settled, after a few fills) and whether the setting is on.
SCRIPT = """
import json, resource, sys, torch
from torchpose import runtime
{setup}
def fill():
    x = torch.empty(32 << 20)  # 128 MiB
    x.fill_(1.0)
    del x
fill()
faults = []
for _ in range(11):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    fill()
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(json.dumps({{"faults": faults, "applied": runtime._applied}}))
"""

PAGES = (128 << 20) // 4096  # pages of one fill


def _reused(r: dict) -> bool:
    """Some later fill reused the freed block (almost no faults)."""
    return min(r["faults"][3:]) < 0.05 * PAGES


def _fresh(r: dict) -> bool:
    """Every fill faulted on (nearly) all its pages."""
    return min(r["faults"]) > 0.8 * PAGES


def _run(setup: str, cwd=None) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT.format(setup=setup)],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
        cwd=cwd,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _tracker(on: bool) -> str:
    return (
        f"from torchpose.bench.run import compose\nfrom torchpose.tracker import Tracker\n"
        f"Tracker(compose(['retain_freed_memory={str(on).lower()}', 'device=cpu']))"
    )


def test_without_it_every_new_large_array_faults_its_pages():
    r = _run("")
    assert not r["applied"]
    assert _fresh(r), r


def test_retained_blocks_are_reused_without_faults():
    r = _run("assert runtime.retain_freed_memory() and runtime.retain_freed_memory()  # idempotent")
    assert r["applied"]
    assert _reused(r), r


@pytest.mark.parametrize("on", [True, False])
def test_tracker_applies_it_as_configured(on):
    r = _run(_tracker(on))
    assert r["applied"] is on
    assert _reused(r) if on else _fresh(r), r


def test_cli_applies_it_before_the_command(tmp_path):
    """``torchpose build`` on a missing video fails in the command, after the guard applied the setting."""
    setup = (
        "from torchpose import cli\n"
        "try:\n"
        f"    cli.main(['build', 'video={tmp_path / 'none.mp4'}', 'output_dir={tmp_path / 'out'}'])\n"
        "except SystemExit as e:\n"
        "    assert e.code != 0\n"
    )
    r = _run(setup, cwd=tmp_path)
    assert r["applied"]
