"""Issue 14, item 10: Ctrl-C while the command line starts exits 130 without a traceback."""

from __future__ import annotations


def test_ctrl_c_while_the_cli_starts_exits_130_without_a_traceback() -> None:
    import subprocess
    import sys

    code = ("import builtins\n"
            "real = builtins.__import__\n"
            "def imp(name, *a, **k):\n"
            "    if name == 'app' or name.endswith('cli.app'):\n"
            "        raise KeyboardInterrupt\n"
            "    return real(name, *a, **k)\n"
            "builtins.__import__ = imp\n"
            "from ctxlog.cli import main\n"
            "main()\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 130 and "Traceback" not in res.stderr and "interrupted" in res.stderr
