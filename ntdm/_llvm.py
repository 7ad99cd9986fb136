"""Locate a libLLVM that Dr.Jit's LLVM backend can use (version >= 16).

Dr.Jit's CPU backend (Mitsuba variant ``llvm_ad_rgb``) JIT-compiles through libLLVM, which it
loads at run time. libLLVM 15 and older crash inside the JIT ("Cannot select: fminimum"), so we
look for the newest libLLVM >= 16 on the usual library paths and hand it to Dr.Jit through
``DRJIT_LIBLLVM_PATH`` before drjit is imported. Pure standard library: the set-up script runs
this file with the system Python before any virtual environment exists
(``python3 ntdm/_llvm.py`` prints the chosen path, exit 1 when there is none).
"""
from __future__ import annotations

import glob
import os
import re
import sys

MIN_VERSION = 16

_SEARCH_DIRS = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib64",
    "/usr/lib",
    "/usr/local/lib",
    "/opt/homebrew/opt/llvm/lib",
    "/usr/local/opt/llvm/lib",
)

INSTALL_HINT = (
    "Dr.Jit's CPU backend needs libLLVM >= 16 (libLLVM 15 crashes inside the JIT). "
    "On Debian/Ubuntu: `apt-get update && apt-get install -y libllvm19`; elsewhere install "
    "LLVM >= 16 and set DRJIT_LIBLLVM_PATH=/path/to/libLLVM.so."
)


def _version_of(path: str) -> int | None:
    """Major version from a file name such as libLLVM-19.so, libLLVM.so.19.1 or libLLVM-16.0.6.so."""
    name = os.path.basename(path)
    m = re.match(r"libLLVM[-.]?(?:so\.)?(\d+)", name) or re.match(r"libLLVM\.so\.(\d+)", name)
    if m:
        return int(m.group(1))
    # /usr/lib/llvm-19/lib/libLLVM.so: the version sits in the directory name.
    m = re.search(r"llvm-(\d+)", path)
    return int(m.group(1)) if m else None


def candidates() -> list[tuple[int, str]]:
    """All libLLVM shared objects found, as (major version, path), newest first."""
    found: dict[str, int] = {}
    patterns = [os.path.join(d, "libLLVM*.so*") for d in _SEARCH_DIRS]
    patterns += ["/usr/lib/llvm-*/lib/libLLVM*.so*", "/usr/lib/llvm*/lib/libLLVM*.so*"]
    patterns += [os.path.join(d, "libLLVM*.dylib") for d in _SEARCH_DIRS]
    for pattern in patterns:
        for path in glob.glob(pattern):
            version = _version_of(path)
            real = os.path.realpath(path)
            if version is not None and os.path.isfile(real) and real not in found:
                found[real] = version
    return sorted(((v, p) for p, v in found.items()), reverse=True)


def find_libllvm(min_version: int = MIN_VERSION) -> str | None:
    """Path of the newest libLLVM with major version >= ``min_version``, or None."""
    for version, path in candidates():
        if version >= min_version:
            return path
    return None


def configure() -> str | None:
    """Point Dr.Jit at a usable libLLVM unless the user already chose one.

    Returns the path in use, or None when no libLLVM >= 16 exists (the LLVM variant is then
    unusable; :func:`ntdm.variant.select_variant` reports it with :data:`INSTALL_HINT`).
    """
    chosen = os.environ.get("DRJIT_LIBLLVM_PATH")
    if chosen:
        return chosen
    path = find_libllvm()
    if path is not None:
        os.environ["DRJIT_LIBLLVM_PATH"] = path
    return path


def too_old_message() -> str:
    """Explain which libLLVM versions exist and why none of them works."""
    older = [f"{p} (version {v})" for v, p in candidates()]
    have = "; found only: " + ", ".join(older) if older else "; none was found"
    return INSTALL_HINT + have + "."


if __name__ == "__main__":
    path = find_libllvm()
    if path is None:
        print(too_old_message(), file=sys.stderr)
        sys.exit(1)
    print(path)
