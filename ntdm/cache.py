"""The user cache: small derived files that make a fresh process quicker and are never results.

It lives in ``$NTDM_CACHE_DIR`` (default ``~/.cache/ntdm``) and holds, keyed by the state of the
package's source files (:func:`source_stat_key`), the text of each command's ``--help``
(ntdm.cli) and the package's source digest (ntdm.fingerprint.source_digest). Deleting the folder
is always safe: what it held is computed again. This module imports nothing heavy, so that
``ntdm COMMAND --help`` stays quick.
"""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path


def cache_dir() -> Path:
    """``$NTDM_CACHE_DIR``, or ``~/.cache/ntdm`` when it is unset or empty."""
    return Path(os.environ.get("NTDM_CACHE_DIR") or Path.home() / ".cache" / "ntdm")


def source_files(package: str | os.PathLike) -> list[Path]:
    """The ``.py`` files under ``package`` (outside ``__pycache__``), sorted: what the source digest
    (ntdm.fingerprint) hashes and :func:`source_stat_key` stats."""
    return [p for p in sorted(Path(package).rglob("*.py")) if "__pycache__" not in p.parts]


def source_stat_key(package: str | os.PathLike, salt: str = "") -> str:
    """sha256 (hex) over the path, size and modification time (ns) of every ``.py`` file under
    ``package``, the Python version and ``salt``.

    The same test as Python's own bytecode cache, at nanosecond resolution: an edit, a checkout or
    another install of the package changes the key, and the key costs one ``stat`` per file
    (milliseconds for the whole package) instead of reading the sources.
    """
    h = hashlib.sha256(f"{sys.version}|{salt}".encode())
    for path in source_files(package):
        st = path.stat()
        h.update(f"{path}|{st.st_size}|{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def read_cached(path: str | os.PathLike) -> str | None:
    """The text of a cache file, or None when there is none (or it cannot be read)."""
    try:
        return Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None


def write_cached(path: str | os.PathLike, text: str) -> None:
    """Write a cache file atomically (a temporary sibling, then ``os.replace``), so that a process
    started beside this one reads the old file or the whole new one; a cache that cannot be
    written (a read-only home) is skipped: only speed is lost."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError:
        try:
            tmp.unlink()
        except OSError:
            pass
