"""Running the ``torchpose`` console script in a subprocess, as a user does, for the command-line tests."""

import os
import subprocess
import sys

ENV = dict(os.environ, HYDRA_FULL_ERROR="0")


def run(*args, cwd=None, env=None, timeout=300):
    """``python -m torchpose.cli ARGS`` -> the finished process (text output captured)."""
    return subprocess.run(
        [sys.executable, "-m", "torchpose.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=ENV if env is None else env,
        timeout=timeout,
    )


def one_error_line(p, code=2):
    """The process failed with exit ``code`` and said exactly one ``torchpose: error:`` line, no traceback."""
    assert p.returncode == code, p.stderr
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("torchpose: error:"), p.stderr
    assert "Traceback" not in p.stdout + p.stderr
