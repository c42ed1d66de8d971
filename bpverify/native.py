"""Building bpverify's C helpers on first use: the explorer's kernel and the compiler's resume extension.

A helper is compiled with the system's C compiler (`$CC`, else cc, gcc or clang: the one SPIN needs too)
into the first of bpverify's per-user folders that no one else can write, under a name that carries a hash
of its source, atomically (builds may run side by side). Where none can be built, callers do without.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from .cache import private, user_folders

__all__ = ["built", "compile_c"]

T = TypeVar("T")


def built(filename: str, build: Callable[[Path], None], load: Callable[[Path], T]) -> T | None:
    """`load(path)` of `filename` in a private user folder, `build(path)` first if it is not there yet;
    None where neither folder serves (no compiler, a failed build, a folder others can write)."""
    if os.name != "posix":
        return None
    for folder in user_folders():
        path = folder / filename
        try:
            folder.mkdir(mode=0o700, parents=True, exist_ok=True)
            if not private(folder):
                continue
            if not path.exists():
                build(path)
            return load(path)
        except (OSError, ImportError, subprocess.SubprocessError):
            continue
    return None


def compile_c(source: Path, path: Path, flags: list[str]) -> None:
    """Compile `source` into the shared library `path` (atomically)."""
    compiler = next((c for c in (os.environ.get("CC"), "cc", "gcc", "clang") if c and shutil.which(c)), None)
    if compiler is None:
        raise OSError("no C compiler")
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=path.parent)
    os.close(fd)
    try:
        subprocess.run([compiler, "-O2", "-shared", "-fPIC", *flags, "-o", tmp, str(source)],
                       check=True, capture_output=True, timeout=120)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
