"""The install (issue #18, item 6): every runtime dependency is used, the optional extras are
imported only where they are needed, and the Makefile picks the first Python >= 3.11 on PATH."""

from __future__ import annotations

import ast
import re
import shutil
import subprocess
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("ctxlog", "converters", "viewers")


def _norm(dist: str) -> str:
    """A distribution name as PEP 503 compares them (case, '-', '_', '.' folded)."""
    return re.sub(r"[-_.]+", "-", dist).lower()


def _requirement_name(req: str) -> str:
    """"rerun-sdk==0.41.0  # ..." -> "rerun-sdk"; "dask[distributed]>=2024.1" -> "dask"."""
    m = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", req)
    assert m, req
    return _norm(m.group(1))


def _project() -> dict:
    with open(REPO / "pyproject.toml", "rb") as f:
        return tomllib.load(f)["project"]


def _sources() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py"))


def _imported_top_names(tree: ast.AST) -> set[str]:
    """Top-level module names of every absolute import anywhere in ``tree``."""
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def _import_names_of() -> dict[str, set[str]]:
    """Distribution (normalized) -> the top-level import names it installs (from the installed metadata)."""
    out: dict[str, set[str]] = {}
    for name, dists in packages_distributions().items():
        for d in dists:
            out.setdefault(_norm(d), set()).add(name)
    return out


def test_every_runtime_dependency_is_imported_by_the_code() -> None:
    deps = [_requirement_name(r) for r in _project()["dependencies"]]
    names_of = _import_names_of()
    missing = [d for d in deps if d not in names_of]
    assert not missing, f"runtime dependencies not installed in this environment: {missing}"
    used: set[str] = set()
    for p in _sources():
        used |= _imported_top_names(ast.parse(p.read_text(), str(p)))
    unused = {d: sorted(names_of[d]) for d in deps if not names_of[d] & used}
    assert not unused, f"dependencies no module of {PACKAGES} imports (dist -> import names): {unused}"


def _guarded_top_level_imports(path: Path, names: set[str]) -> list[tuple[int, str]]:
    """Module-level imports of ``names`` in ``path`` that no ``try: ... except ImportError`` guards
    (imports inside functions run only when the feature is used, so they are fine)."""
    tree = ast.parse(path.read_text(), str(path))
    bad: list[tuple[int, str]] = []

    def guards(handler: ast.ExceptHandler) -> bool:
        t = handler.type
        kinds = t.elts if isinstance(t, ast.Tuple) else [t]
        return t is None or any(isinstance(k, ast.Name) and k.id in ("ImportError", "ModuleNotFoundError")
                                for k in kinds)

    def visit(stmts: list[ast.stmt], guarded: bool) -> None:
        for s in stmts:
            if isinstance(s, ast.Import | ast.ImportFrom):
                hit = _imported_top_names(s) & names
                if hit and not guarded:
                    bad.append((s.lineno, ", ".join(sorted(hit))))
            elif isinstance(s, ast.Try):
                visit(s.body, guarded or any(guards(h) for h in s.handlers))
                for h in s.handlers:
                    visit(h.body, guarded)
                visit(s.orelse, guarded)
                visit(s.finalbody, guarded)
            elif isinstance(s, ast.If | ast.With):
                visit(s.body, guarded)
                visit(getattr(s, "orelse", []), guarded)
            elif isinstance(s, ast.ClassDef):
                visit(s.body, guarded)
            # function bodies: imported on use, not at import time

    visit(tree.body, False)
    return bad


def _extra_import_names() -> set[str]:
    """Import names of the optional extras' distributions that the core dependencies do not also install."""
    proj = _project()
    core = {_requirement_name(r) for r in proj["dependencies"]}
    extras = {_requirement_name(r) for k, reqs in proj["optional-dependencies"].items() if k != "dev"
              for r in reqs} - core
    names_of = _import_names_of()
    names = set().union(*(names_of.get(d, {d.replace("-", "_")}) for d in extras))
    return names - set().union(*(names_of.get(d, set()) for d in core))


def test_optional_extras_are_not_imported_at_module_top_level() -> None:
    names = _extra_import_names()
    assert {"dask", "foxglove"} <= names, names  # ctxlog[dask], ctxlog[foxglove]
    bad = {str(p.relative_to(REPO)): hits for p in _sources() if (hits := _guarded_top_level_imports(p, names))}
    assert not bad, f"optional extras imported at module level without an ImportError guard: {bad}"


def test_every_module_imports_without_the_extras() -> None:
    """Import every module of the three packages with the extras hidden (as after a plain `pip install .`)."""
    names = sorted(_extra_import_names())
    code = f"""
import importlib, importlib.abc, pkgutil, sys
HIDDEN = {names!r}
class Hide(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in HIDDEN:
            raise ModuleNotFoundError(f"No module named {{name!r}} (hidden by the test)", name=name)
        return None
sys.meta_path.insert(0, Hide())
for n in HIDDEN:
    for m in [m for m in sys.modules if m == n or m.startswith(n + ".")]:
        del sys.modules[m]
count = 0
for pkg in {list(PACKAGES)!r}:
    mod = importlib.import_module(pkg)
    for info in pkgutil.walk_packages(mod.__path__, pkg + "."):
        if info.name.rsplit(".", 1)[-1] != "__main__":  # `python -m` entry points run the CLI
            importlib.import_module(info.name)
            count += 1
print(count)
"""
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    assert int(r.stdout.split()[-1]) > 50  # every module was walked, not an empty package list


# --------------------------------------------------------------------------------------------
# Makefile: PYTHON is the first of python3.13, python3.12, python3.11, python3 that is >= 3.11


FAKE_VERSION = """import sys
version, code = sys.argv[1], sys.argv[2]
sys.version_info = tuple(int(x) for x in version.split("."))  # what `sys.version_info < (3, 11)` sees
sys.argv = ["-c"]
exec(code)
"""


def _stub(d: Path, name: str, version: tuple[int, int, int]) -> None:
    """An executable ``name`` that runs ``-c CODE`` in the real interpreter with sys.version_info
    set to ``version``, and otherwise only echoes its arguments."""
    (d / "fake_version.py").write_text(FAKE_VERSION)
    v = ".".join(map(str, version))
    p = d / name
    p.write_text("#!/bin/sh\n"
                 f'if [ "$1" = "-c" ]; then exec {sys.executable} {d / "fake_version.py"} {v} "$2"; fi\n'
                 f'echo "{name} {v} $*"\n')
    p.chmod(0o755)


def _make(tmp_path: Path, stubs: dict[str, tuple[int, int, int]], *args: str) -> subprocess.CompletedProcess[str]:
    make = shutil.which("make")
    if make is None:
        pytest.skip("make is not installed")
    work, bin_ = tmp_path / "proj", tmp_path / "bin"
    work.mkdir()
    bin_.mkdir()
    shutil.copy(REPO / "Makefile", work / "Makefile")
    for name, v in stubs.items():
        _stub(bin_, name, v)
    env = {"PATH": str(bin_), "HOME": str(tmp_path)}
    return subprocess.run([make, "--no-print-directory", *args, ".venv/bin/python"], cwd=work, env=env,
                          capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize(("stubs", "chosen"), [
    ({"python3": (3, 12, 1)}, "python3"),                                        # only a python3 (3.12)
    ({"python3.12": (3, 12, 3), "python3": (3, 9, 18)}, "python3.12"),
    ({"python3.13": (3, 10, 0), "python3.11": (3, 11, 9), "python3": (3, 13, 0)}, "python3.11"),  # misnamed 3.13
    ({"python3.12": (3, 10, 2), "python3": (3, 11, 0)}, "python3"),
])
def test_makefile_picks_the_first_python_at_least_3_11(tmp_path: Path, stubs: dict, chosen: str) -> None:
    r = _make(tmp_path, stubs, "-n")
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"{chosen} -m venv .venv" in r.stdout.splitlines(), r.stdout


def test_makefile_without_a_python_3_11_says_so(tmp_path: Path) -> None:
    r = _make(tmp_path, {"python3": (3, 10, 12), "python3.9": (3, 9, 0)})
    assert r.returncode != 0
    assert ("error: no Python >= 3.11 found on PATH (tried python3.13, python3.12, python3.11, python3); "
            "pass PYTHON=...") in r.stdout + r.stderr
    assert not (tmp_path / "proj" / ".venv").exists()


def test_makefile_python_override(tmp_path: Path) -> None:
    r = _make(tmp_path, {"python3": (3, 12, 0), "mypython": (3, 11, 2)}, "-n", "PYTHON=mypython")
    assert r.returncode == 0 and "mypython -m venv .venv" in r.stdout.splitlines(), r.stdout + r.stderr
