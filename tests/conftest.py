import logging
import os
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("TORCHPOSE_DATA", REPO.parent / "shared" / "data"))


def pytest_addoption(parser):
    parser.addoption("--device", default="cpu", help="device to run the device-parametrised tests on (cpu, cuda)")


@pytest.fixture(autouse=True)
def _docs_elsewhere(tmp_path_factory, monkeypatch):
    """The experiments publish their tables into a temporary docs folder during the tests (TORCHPOSE_DOCS,
    experiments/common.py), never into the repository's docs/."""
    monkeypatch.setenv("TORCHPOSE_DOCS", str(tmp_path_factory.mktemp("docs")))


@pytest.fixture(autouse=True)
def _no_closed_log_streams():
    """An in-process Hydra run (the fuzz tests call ``torchpose.cli.main``) leaves logging handlers on the
    stream pytest captured for that test; after the test that stream is closed, and a later test's log lines
    would print "Logging error" tracebacks. Such handlers are dropped after every test."""
    yield
    for logger in [logging.getLogger(), *logging.Logger.manager.loggerDict.values()]:
        for h in list(getattr(logger, "handlers", [])):
            stream = getattr(h, "stream", None)
            if stream is not None and getattr(stream, "closed", False):
                logger.removeHandler(h)


@pytest.fixture
def device(request) -> torch.device:
    return torch.device(request.config.getoption("--device"))


@pytest.fixture
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.skip(f"real test data not found at {DATA} (set TORCHPOSE_DATA or check out ../shared)")
    return DATA
