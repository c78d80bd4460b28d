"""Dask is an extra (``pip install "ctxlog[dask]"``): without it, ``--scheduler`` says so by name."""

from __future__ import annotations

import sys

import pytest

from ctxlog.audit.runner import run_dask
from ctxlog.errors import InputError


def test_scheduler_without_dask_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # as if the extra were not installed
    with pytest.raises(InputError, match=r'--scheduler .*Dask is not installed: pip install "ctxlog\[dask\]"'):
        next(run_dask(iter([]), lambda task: task, "tcp://127.0.0.1:8786"))
