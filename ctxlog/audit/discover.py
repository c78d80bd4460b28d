"""Find every log in an archive and give each a content hash.

A *source* is one recording: a canonical MCAP file, a ROS1 ``.bag``, a ROS2 bag directory, a
Raven CSV + video set, or a JIGSAWS trial (kinematics + transcription + video). Discovery is
delegated to ``converters.discover`` when the converters package provides it; otherwise only
the formats recognisable without it are found (MCAP files, ``.bag`` files, ROS2 bag folders).

Outputs of earlier audits are never picked up: the ``--out`` directory and any directory that
holds an audit marker file (``.ctxlog-audit``) are skipped.

Nothing found is dropped silently: directory links are followed (a link back into the archive
is covered by its target; a loop is listed as a source of its own), and every file with a log
suffix (``.mcap``, ``.bag``, ``.csv``, ``.db3``) that no recognised recording claims, every
dangling link and every link loop is listed as format ``unknown``, so that the audit reports
its own error for it. Names are paths relative to the archive as found (a link is named by
where it sits, not by its target); bytes that are not UTF-8 are shown as ``\\xNN``.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from converters.api import discover as converters_discover

MARKER = ".ctxlog-audit"  # written into every audit output directory
_CHUNK = 1 << 20
#: suffixes of files that are listed even when no converter recognises them
LOG_SUFFIXES = (".mcap", ".bag", ".csv", ".db3")


def safe_text(s: str) -> str:
    """``s`` with undecodable file-name bytes (Python's surrogate escapes) written as ``\\xNN``:
    safe for SQLite, JSON, HTML and terminals."""
    return s.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


def real_path(p: Path) -> Path:
    """``p.resolve()``, or the absolute path when the link cannot be resolved (a loop)."""
    try:
        return p.resolve()
    except (RuntimeError, OSError):
        return Path(os.path.abspath(p))


def link_problem(p: Path) -> str | None:
    """Why ``p`` (a symbolic link) leads nowhere: "symbolic link loop", "dangling symbolic link
    to TARGET"; None when it resolves (or is no link)."""
    if not p.is_symlink():
        return None
    try:
        p.resolve(strict=True)
    except RuntimeError:
        return "symbolic link loop"
    except OSError as err:
        if getattr(err, "errno", None) == 40:  # ELOOP
            return "symbolic link loop"
        try:
            target = os.readlink(p)
        except OSError:
            target = "?"
        return f"dangling symbolic link to {safe_text(target)}"
    return None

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
            elif p.is_file():
                out.add(p)
        return sorted(out)

    def readable(self) -> bool:
        """Every path of the recording exists (no dangling link or loop)."""
        return all(p.exists() for p in self.paths)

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

    Renaming or moving the archive does not change the hash; changing one byte does. A source
    with a path that cannot be read (dangling link, loop, no permission) gets a hash of its own
    location instead: its error is its own, never shared with a file of the same bytes.
    """
    try:
        return _content_hash(source)
    except OSError:
        pass
    ident = "\n".join(str(real_path(p)) for p in source.paths)
    return "unreadable-" + hashlib.sha256(safe_text(ident).encode()).hexdigest()


def _content_hash(source: Source) -> str:
    if not source.readable():
        raise FileNotFoundError(source.primary)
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
    rp = real_path(path)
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


def _walk(root: Path, exclude: Sequence[Path]) -> tuple[list[Path], list[Path], list[Path]]:
    """(files, linked directories to search, broken links) under ``root``, following directory
    links once each: a link into an already searched directory (or back into the archive) is
    covered by its target, a loop or dangling link is returned as broken."""
    files: list[Path] = []
    linked: list[Path] = []
    broken: list[Path] = []
    seen: set[tuple[int, int]] = set()
    stack = [root]
    while stack:
        top = stack.pop()
        try:
            st = top.stat()
        except OSError:
            broken.append(top)
            continue
        if (st.st_dev, st.st_ino) in seen:
            continue
        seen.add((st.st_dev, st.st_ino))
        def unreadable(err: OSError) -> None:  # a folder that cannot be listed gets a row of its own
            if err.filename is not None:
                broken.append(Path(err.filename))

        for dirpath, dirnames, filenames in os.walk(top, onerror=unreadable):
            d = Path(dirpath)
            if MARKER in filenames or _excluded(d, exclude):
                dirnames[:] = []
                continue
            for name in list(dirnames):
                q = d / name
                if q.is_symlink():
                    if link_problem(q) is not None:
                        broken.append(q)
                    else:
                        linked.append(q)
                        stack.append(q)
            for name in filenames:
                q = d / name
                (broken if link_problem(q) is not None else files).append(q)
    # a linked directory whose target was searched already is not searched again
    return sorted(files), [q for q in linked if _outside(q, root)], sorted(broken)


def _outside(link: Path, root: Path) -> bool:
    rr, rt = real_path(root), real_path(link)
    return not (rt == rr or rr in rt.parents or rt in rr.parents)


def _name(p: Path, base: Path) -> str:
    """``p`` relative to ``base`` as found (links not followed), POSIX style, printable."""
    a, b = os.path.abspath(p), os.path.abspath(base)
    try:
        rel = Path(a).relative_to(b).as_posix()
    except ValueError:
        try:
            rel = real_path(p).relative_to(real_path(base)).as_posix()
        except ValueError:
            rel = str(p)
    return safe_text(rel)


def discover(archive: str | os.PathLike[str], *, exclude: Iterable[str | os.PathLike[str]] = ()
             ) -> list[Source]:
    """Every recording under ``archive`` (recursively), sorted by name.

    Args:
        archive: a directory (or a single log file).
        exclude: directories to skip (the audit's own output directory).
    """
    root = Path(archive)
    ex = [real_path(Path(e)) for e in exclude]
    if root.is_file():
        items: list[tuple[str, Any]] = [(_detect(root), root)]
        base = root.parent
        walked: list[Path] = []
        broken: list[Path] = []
    else:
        walked, linked, broken = _walk(root, ex)
        base = root
        items = []
        for top in [root, *linked]:
            found = list(converters_discover(top))
            # log-like files the converters do not recognise: report them as bad
            listed = {real_path(Path(x)) for _, p in found for x in (p if isinstance(p, (list, tuple)) else [p])}
            found += [(fmt, f) for fmt, f in _fallback_discover(top)
                      if fmt != "rosbag2" and real_path(f) not in listed
                      and not any(d in listed for d in real_path(f).parents)]
            items += found
    out: dict[tuple[Path, ...], Source] = {}
    for fmt, p in items:
        paths = tuple(Path(x) for x in p) if isinstance(p, (list, tuple)) else (Path(p),)
        if fmt == "jigsaws" and paths[0].is_file():
            paths = (paths[0], *_jigsaws_siblings(paths[0]))
        if not paths or any(_excluded(x, ex) for x in paths):
            continue
        if any(x.name.endswith(".part") for x in paths):
            continue  # an unfinished output of some writer
        out.setdefault(paths, Source(str(fmt), paths, _name(paths[0], base)))
    # nothing found is dropped: unclaimed log-like files, dangling links and loops get a row
    claimed = {os.path.abspath(x) for src in out.values() for x in src.paths}
    claimed_dirs = [os.path.abspath(x) + os.sep for src in out.values() for x in src.paths if x.is_dir()]
    claimed_real = {real_path(x) for src in out.values() for x in src.paths}
    for f in [*walked, *broken]:
        a = os.path.abspath(f)
        if a in claimed or any(a.startswith(d) for d in claimed_dirs) or f.name.endswith(".part"):
            continue
        if f in broken or (f.suffix.lower() in LOG_SUFFIXES and not f.name.endswith("_frames.csv")
                           and real_path(f) not in claimed_real):
            out.setdefault((f,), Source("unknown", (f,), _name(f, base)))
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
