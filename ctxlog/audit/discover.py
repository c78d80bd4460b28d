"""Find every log in an archive and give each a content hash.

A *source* is one recording: a canonical MCAP file, a ROS1 ``.bag``, a ROS2 bag directory, a
Raven CSV + video set, or a JIGSAWS trial (kinematics + transcription + video). Discovery is
delegated to ``converters.discover`` when the converters package provides it; otherwise only
the formats recognisable without it are found (MCAP files, ``.bag`` files, ROS2 bag folders).

Outputs of earlier audits are never picked up: the ``--out`` directory and any directory that
holds an audit marker file (``.ctxlog-audit``) are skipped.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

MARKER = ".ctxlog-audit"  # written into every audit output directory
_CHUNK = 1 << 20

#: formats that are already canonical ctxlog MCAP candidates (checked again by profile)
MCAP_FORMATS = frozenset({"mcap", "ctxlog", "canonical", "ctxlog-mcap"})


@dataclass(frozen=True)
class Source:
    """One recording found in the archive.

    Attributes:
        format: source format name (``mcap``, ``rosbag1``, ``rosbag2``, ``raven-csv``, ``jigsaws``, ...).
        paths: the files or directories that make up the recording (first = primary).
        name: a short human name (relative path of the primary input, POSIX style).
    """

    format: str
    paths: tuple[Path, ...]
    name: str

    @property
    def primary(self) -> Path:
        return self.paths[0]

    def files(self) -> list[Path]:
        """Every regular file of the recording (directories expanded), sorted."""
        out: set[Path] = set()
        for p in self.paths:
            if p.is_dir():
                out.update(q for q in p.rglob("*") if q.is_file())
            elif p.exists():
                out.add(p)
        return sorted(out)

    def stat_signature(self) -> str:
        """Cheap change detector: (path, size, mtime_ns) of every file, as one string."""
        parts = []
        for f in self.files():
            st = f.stat()
            parts.append(f"{f}|{st.st_size}|{st.st_mtime_ns}")
        return "\n".join(parts)

    def size_bytes(self) -> int:
        return sum(f.stat().st_size for f in self.files())


def sha256_file(path: Path, h: Any | None = None) -> Any:
    """Stream a file into a sha256 object (1 MiB blocks; memory stays flat)."""
    h = h if h is not None else hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(_CHUNK):
            h.update(block)
    return h


def content_hash(source: Source) -> str:
    """sha256 over every input file of a source: its name relative to the source and its bytes.

    Renaming or moving the archive does not change the hash; changing one byte does.
    """
    files = source.files()
    if len(files) == 1 and not source.primary.is_dir():
        return sha256_file(files[0]).hexdigest()
    roots = [p if p.is_dir() else p.parent for p in source.paths]
    base = Path(os.path.commonpath([str(r) for r in roots])) if roots else Path()
    h = hashlib.sha256()
    for f in files:
        h.update(f.relative_to(base).as_posix().encode() + b"\0")
        sha256_file(f, h)
        h.update(b"\0")
    return h.hexdigest()


def _excluded(path: Path, exclude: Sequence[Path]) -> bool:
    rp = path.resolve()
    for ex in exclude:
        if rp == ex or ex in rp.parents:
            return True
    # any ancestor holding an audit marker is an earlier audit's output
    return any((d / MARKER).exists() for d in [rp, *rp.parents] if d.is_dir())


def _fallback_discover(root: Path) -> list[tuple[str, Any]]:
    """Formats recognisable without the converters package."""
    found: list[tuple[str, Any]] = []
    ros2_dirs: set[Path] = set()
    for dirpath, dirnames, filenames in os.walk(root):
        d = Path(dirpath)
        if MARKER in filenames:
            dirnames[:] = []
            continue
        if "metadata.yaml" in filenames and any(f.endswith((".db3", ".mcap")) for f in filenames):
            ros2_dirs.add(d)
            found.append(("rosbag2", d))
            dirnames[:] = []
            continue
        dirnames.sort()
        for f in sorted(filenames):
            p = d / f
            if f.endswith(".mcap"):
                found.append(("mcap", p))
            elif f.endswith(".bag"):
                found.append(("rosbag1", p))
    return found


def _converters_discover() -> Any | None:
    # converters.api, not converters: an editable install made before converters/__init__.py
    # existed maps the package as a namespace package (the lead knows; reinstall fixes it)
    try:
        from converters import api
    except ImportError:
        return None
    return getattr(api, "discover", None)


def discover(archive: str | os.PathLike[str], *, exclude: Iterable[str | os.PathLike[str]] = ()
             ) -> list[Source]:
    """Every recording under ``archive`` (recursively), sorted by name.

    Args:
        archive: a directory (or a single log file).
        exclude: directories to skip (the audit's own output directory).
    """
    root = Path(archive)
    ex = [Path(e).resolve() for e in exclude]
    if root.is_file():
        items: list[tuple[str, Any]] = [(_detect(root), root)]
        base = root.parent
    else:
        fn = _converters_discover()
        items = list(fn(root)) if fn is not None else _fallback_discover(root)
        base = root
        if fn is not None:  # log-like files the converters do not recognise: report them as bad
            listed = {Path(x).resolve() for _, p in items
                      for x in (p if isinstance(p, (list, tuple)) else [p])}
            items += [(fmt, f) for fmt, f in _fallback_discover(root)
                      if fmt != "rosbag2" and f.resolve() not in listed
                      and not any(d in listed for d in f.resolve().parents)]
    out: dict[tuple[Path, ...], Source] = {}
    for fmt, p in items:
        paths = tuple(Path(x) for x in p) if isinstance(p, (list, tuple)) else (Path(p),)
        if fmt == "jigsaws" and paths[0].is_file():
            paths = (paths[0], *_jigsaws_siblings(paths[0]))
        if not paths or any(_excluded(x, ex) for x in paths):
            continue
        if any(x.name.endswith(".part") for x in paths):
            continue  # an unfinished output of some writer
        prim = paths[0]
        try:
            name = prim.resolve().relative_to(base.resolve()).as_posix()
        except ValueError:
            name = str(prim)
        out.setdefault(paths, Source(str(fmt), paths, name))
    return sorted(out.values(), key=lambda s: s.name)


def _jigsaws_siblings(kin: Path) -> list[Path]:
    """Transcription and video files of a JIGSAWS trial (same stem, anywhere in its task folder),
    so that the content hash covers everything the conversion reads."""
    root = kin.parent.parent.parent if kin.parent.name == "AllGestures" else kin.parent
    return sorted(p for p in root.rglob(f"{kin.stem}*") if p.is_file() and p != kin
                  and "AllGestures" not in p.parent.name)


def _detect(path: Path) -> str:
    try:
        from converters import api

        det = getattr(api, "detect", None)
        if det is not None:
            return str(det(path))
    except Exception:  # unknown formats fall back to the suffix
        pass
    return "mcap" if path.suffix == ".mcap" else "rosbag1" if path.suffix == ".bag" else "unknown"
