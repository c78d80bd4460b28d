"""Shared fixtures: where the real recordings are, and sample logs."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
SAMPLE_LOGS = REPO / "sample_logs"

# A shell without job control starts background jobs (`make test &`) with SIGINT ignored, and an
# ignored signal stays ignored across exec: the Ctrl-C tests' child processes would never see the
# SIGINT they are sent. A handled signal is reset to the default at exec, so the children start
# with Python's own KeyboardInterrupt handler whichever way the suite was started.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data (real Raven II, JIGSAWS and COMPASS recordings); skips when absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real recordings not found at {SHARED_DATA} (a fresh clone has no ../shared; CI has it)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def sample_logs() -> Path:
    return SAMPLE_LOGS
