"""The compile cache: compiled tables kept on disk, so that a model checked once flies without compiling again.

An entry is found by a key over everything this process decides the tables by (the model file's bytes and
resolved path, the parameters used, the compile options, the Python and numpy versions, the process's string
hashing (``PYTHONHASHSEED``: it decides the order a set of strings iterates in), and a hash of bpverify's own
``.py`` and ``.c`` files), and holds, besides the `CompiledProgram`, the files the compile
depended on with their hashes: every project module loaded (each module in `sys.modules` outside the
standard library and site-packages) and every file opened while the model was imported, built and compiled.
A lookup hashes those files again: any change is a miss, and so is an entry that cannot be read.

The folder is ``$BPVERIFY_CACHE`` (``off``: no cache), else ``$XDG_CACHE_HOME/bpverify/compiled`` (else
``~/.cache/bpverify/compiled``), else one in the temporary directory, and only ever a folder that no one but
this user can write (entries are pickles). `record_folder` is where the record of checks lives.
"""

from __future__ import annotations

import functools
import gzip
import hashlib
import json
import os
import pickle
import site
import sys
import sysconfig
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from .program import CompiledProgram

__all__ = ["cached_compile", "compiled_folder", "library_dirs", "private", "private_folder", "record_folder",
           "source_key", "tracking", "user_folders"]

_FORMAT = 1
_STARTED = time.time_ns()  # a module file changed after this may not be the code this process runs
_ACTIVE: dict[int, set[str]] = {}  # the open tracking blocks' reads, by id
_OPENED: dict[str, tuple[int, int] | None] = {}  # (mtime_ns, size) of each file at its last tracked open
_IMPORT_READS: set[str] = set()  # files opened while a model module was being imported
_IMPORTED: dict[str, str | None] = {}  # digest of each project source at its first read outside tracking


def user_folders() -> list[Path]:
    """bpverify's per-user folders, best first: ``$XDG_CACHE_HOME/bpverify`` (else ``~/.cache/bpverify``),
    then one in the temporary directory."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return [Path(base) / "bpverify", Path(tempfile.gettempdir()) / f"bpverify-{os.getuid()}"]


def private(folder: Path) -> bool:
    """Whether only this user can write in `folder`, so that no one else can plant a file there."""
    st = folder.stat()
    return st.st_uid == os.getuid() and not st.st_mode & 0o022


def private_folder(candidates: Iterable[Path]) -> Path | None:
    """The first of `candidates` that exists or can be made (mode 0700) and is `private`."""
    for folder in candidates:
        try:
            folder.mkdir(mode=0o700, parents=True, exist_ok=True)
            if private(folder):
                return folder
        except OSError:
            continue
    return None


def compiled_folder() -> Path | None:
    """The cache's folder, or None when ``BPVERIFY_CACHE=off`` or no private folder can be had."""
    env = os.environ.get("BPVERIFY_CACHE")
    if env == "off":
        return None
    return private_folder([Path(env)] if env else [f / "compiled" for f in user_folders()])


def record_folder() -> Path | None:
    """Where records that outlive a process are kept: ``$BPVERIFY_CACHE`` when it names a folder, else the
    first private `user_folders` (None when there is none)."""
    env = os.environ.get("BPVERIFY_CACHE")
    return private_folder([Path(env)] if env and env != "off" else user_folders())


# -- which files a compile read ------------------------------------------------------------------------------
def _audit(event: str, args: tuple) -> None:
    if event != "open" or not isinstance(args[0], str | bytes):
        return
    flags = args[2] if len(args) > 2 and isinstance(args[2], int) else 0
    if flags & os.O_CREAT or flags & os.O_ACCMODE == os.O_WRONLY:
        return  # an output, not an input
    path = os.path.abspath(os.fsdecode(args[0]))
    if not _ACTIVE:  # outside tracking blocks, a project source as first read (by the import): its module's code
        if path.endswith(".py") and path not in _OPENED and not path.startswith(library_dirs()):
            _OPENED[path] = _stat(path)  # first: the digest's own read comes back here and finds the path noted
            _IMPORTED[path] = _digest(path)
        return
    _OPENED[path] = _stat(path)
    for reads in tuple(_ACTIVE.values()):  # a copy: other threads may open or close blocks
        reads.add(path)


sys.addaudithook(_audit)  # for good: it notes the sources imported from now on, and what tracking blocks read


@contextmanager
def tracking(*, imports: bool = False) -> Iterator[set[str]]:
    """The absolute paths of the files opened inside the block (filled in as they are opened). With
    `imports`, the block imports a model: what it reads counts for every later compile in this process."""
    reads: set[str] = set()
    _ACTIVE[id(reads)] = reads
    try:
        yield reads
    finally:
        del _ACTIVE[id(reads)]
        if imports:
            _IMPORT_READS.update(reads)


def _stat(path: str) -> tuple[int, int] | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_mtime_ns, st.st_size


def _digest(path: str) -> str | None:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


@functools.cache
def library_dirs() -> tuple[str, ...]:
    """Folders whose files are not the project's: the standard library, site-packages, pseudo-filesystems."""
    paths = sysconfig.get_paths()
    dirs = {paths[k] for k in ("stdlib", "platstdlib", "purelib", "platlib")}
    dirs |= {*site.getsitepackages(), site.getusersitepackages(), "/proc", "/sys", "/dev"}
    return tuple(os.path.join(os.path.realpath(d), "") for d in dirs)


@functools.cache
def _bpverify_source() -> str:
    """A hash of bpverify's own source files (an edited compiler makes other tables)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(p for ext in ("*.py", "*.c") for p in root.rglob(ext)):
        h.update(f"{f.relative_to(root)}\0".encode() + f.read_bytes())
    return h.hexdigest()


def _dependencies(reads: Iterable[str]) -> list[tuple[str, str | None]] | None:
    """(path, hash) of the project's files among `reads` and the loaded modules; None when one changed while
    this process used it (the tables may be of the old contents)."""
    modules = {m.__file__ for m in list(sys.modules.values()) if isinstance(getattr(m, "__file__", None), str)}
    own = os.path.join(str(Path(__file__).resolve().parent), "")
    skip = library_dirs()
    deps = {}
    for path in {*reads, *_IMPORT_READS, *modules}:
        real = os.path.realpath(path)
        cached_bytecode = f"{os.sep}__pycache__{os.sep}" in real  # its source is a module of its own
        if real.startswith(skip) or cached_bytecode or real.startswith(own) and real.endswith((".py", ".c")) \
                or real in deps or os.path.isdir(real):
            continue
        deps[real] = _digest(real)
        now = _stat(real)  # after hashing: a change since the file was opened shows here
        changed = _OPENED[path] != now if path in _OPENED else now is not None and now[0] >= _STARTED
        if changed and (path not in _IMPORTED or _IMPORTED[path] != deps[real]):  # not rewritten as it was
            return None
    return sorted(deps.items())


# -- entries ---------------------------------------------------------------------------------------------
def _plain(value: Any) -> Any:
    """`value` for a JSON key that tells tuples from lists."""
    if isinstance(value, tuple):
        return {"tuple": [_plain(v) for v in value]}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    return value


_HASHING = hash("bpverify: the string hashing of this process")  # one value per PYTHONHASHSEED


def _name(path: Path, params: Mapping, settings: Mapping) -> tuple[str, str]:
    """The entry's file name and the prefix it shares with older entries of the same model, parameters and
    settings (which it replaces)."""
    def short(doc: Any) -> str:
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=repr).encode()).hexdigest()[:24]

    prefix = short([str(path.resolve()), _plain(dict(params)), _plain(dict(settings))])
    rest = short([_FORMAT, hashlib.sha256(path.read_bytes()).hexdigest(), sys.version,
                  sys.implementation.cache_tag, np.__version__, _bpverify_source(), _HASHING])
    return f"{prefix}-{rest}.pickle", prefix


def source_key(path: Path, params: Mapping, settings: Mapping) -> str:
    """The key the cache files a model's tables under (model file bytes and resolved path, parameters, compile
    settings, Python, numpy and bpverify versions, string hashing): what a certificate names as its source. The
    files the compile read are not in it: a change to one makes the cache miss, and the recompiled tables then
    show it."""
    return _name(path, params, settings)[0].removesuffix(".pickle")


def _load(entry: Path) -> CompiledProgram | None:
    """The entry's program if its dependencies are unchanged; None for a missing, stale or unreadable entry."""
    try:
        with gzip.open(entry, "rb") as f:
            fmt, deps = pickle.load(f)
            if fmt != _FORMAT or any(_digest(path) != digest for path, digest in deps):
                return None
            program = pickle.load(f)
    except Exception:  # noqa: BLE001 - a missing, truncated or foreign entry is a miss, never an error
        return None
    return program if isinstance(program, CompiledProgram) else None


def _store(entry: Path, prefix: str, deps: list, program: CompiledProgram) -> None:
    """Write the entry atomically and drop the older entries it replaces; failing to store is no error."""
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".pickle", dir=entry.parent)
    try:
        with os.fdopen(fd, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", compresslevel=1) as f:
            pickle.dump((_FORMAT, deps), f, protocol=pickle.HIGHEST_PROTOCOL)
            pickle.dump(program, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, entry)
    except Exception:  # noqa: BLE001 - e.g. a full disk or unpicklable event data: the next run compiles
        os.unlink(tmp)
        return
    except BaseException:  # a time limit (bpverify.limits) or an interrupt: leave no temporary file
        os.unlink(tmp)
        raise
    for old in entry.parent.glob(f"{prefix}-*.pickle"):
        if old != entry:
            old.unlink(missing_ok=True)


def cached_compile(path: Path, params: Mapping, compile_fn: Callable[[], CompiledProgram], *,
                   settings: Mapping = {}, reads: Iterable[str] = ()) -> tuple[CompiledProgram, bool]:
    """The program `compile_fn()` gives for model file `path` with the parameters used, from the cache when
    it holds one: (program, whether it came from the cache).

    `settings` are the other inputs of the compile (options, strategy); `reads` the files opened while the
    model was imported and built. A program from the cache keeps its original ``compile_seconds``.
    """
    folder = compiled_folder()
    if folder is None:
        return compile_fn(), False
    name, prefix = _name(path, params, settings)
    program = _load(folder / name)
    if program is not None:
        return program, True
    with tracking() as more:
        program = compile_fn()
    deps = _dependencies({*reads, *more})
    if deps is not None:
        _store(folder / name, prefix, deps, program)
    return program, False
