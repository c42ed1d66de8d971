"""Finding and loading model files: Python modules exposing ``model(**params)``, and JSON LTS files."""

from __future__ import annotations

import ast
import contextlib
import hashlib
import importlib.util
import inspect
import json
import sys
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import from_bppy
from .bthreads import BProgram
from .cache import cached_compile, source_key, tracking
from .compiler import DEFAULT_MAX_BTHREAD_STATES, compile_program
from .errors import BPError, ModelError
from .explorer.result import KINDS
from .limits import STEP_SECONDS
from .lts_json import load_json_model
from .program import CompiledProgram

__all__ = ["CompiledModel", "ModelFile", "compile_model", "find_models", "json_source", "parse_params", "load_bprogram",
           "load_model"]

_RUN_ONLY = ("deadline", "progress", "report")  # compile options that never change the tables: not in the key


@dataclass(frozen=True)
class ModelFile:
    """A model on disk and what it declares."""

    path: Path
    expect: Any = None  # None, "verified" or a list of kinds
    strategy: str | None = None
    symmetry: tuple = ()  # generators from symmetry(**params) (see bpverify.symmetry)


@dataclass(frozen=True, eq=False)
class CompiledModel:
    """A Python model compiled: the tables, the b-program they came from, its declarations, the parameters
    used, whether the tables came from the compile cache (bpverify.cache), and the cache's key for them."""

    program: CompiledProgram
    bprogram: BProgram
    decl: ModelFile
    used: dict
    cached: bool
    source: str = ""


def find_models(paths: list[str]) -> list[Path]:
    """The model files in `paths`: files as given; in directories, ``*.py`` defining ``model`` and ``*.json``
    files that say they are ``bpverify-lts`` models (other JSON, such as expected results, is skipped)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            for f in sorted(p.iterdir()):
                if f.suffix == ".json" and _is_lts(f) or f.suffix == ".py" and _defines_model(f):
                    out.append(f)
        elif p.is_file():
            out.append(p)
        else:
            raise ModelError(f"{p}: no such file or directory")
    return out


def _is_lts(path: Path) -> bool:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and str(doc.get("format", "")).startswith("bpverify-lts")


def _defines_model(path: Path) -> bool:
    """A module defining ``model``, or a BPpy program (it imports bppy and builds a ``BProgram``)."""
    try:
        tree = ast.parse(path.read_text(), str(path))
    except (SyntaxError, OSError, UnicodeDecodeError):
        return True  # let loading report the error
    if any(isinstance(n, ast.FunctionDef) and n.name == "model" for n in tree.body):
        return True
    return from_bppy.is_bppy_source(tree)


def _import(path: Path):
    digest = hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:10]
    name = f"_bpverify_model_{path.stem}_{digest}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ModelError(f"{path}: not a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    parent = str(path.resolve().parent)
    sys.path.insert(0, parent)
    try:
        with tracking(imports=True):
            spec.loader.exec_module(module)
    except BPError as exc:
        del sys.modules[name]
        raise ModelError(f"{path}: {exc}") from None
    except SyntaxError as exc:
        del sys.modules[name]
        raise ModelError(f"{path}:{exc.lineno}: syntax error: {exc.msg}") from None
    except (Exception, SystemExit) as exc:  # the user's module failed to import, or asked to end the process
        del sys.modules[name]
        if isinstance(exc, ModuleNotFoundError) and (exc.name or "").split(".")[0] == "bppy":
            raise ModelError(f"{path}: {from_bppy.INSTALL}") from None
        line = _user_line(exc, path)
        raise ModelError(f"{path}:{line}: importing the model raised {type(exc).__name__}: {exc}") from None
    except BaseException:  # a time limit (bpverify.limits) or an interrupt: no half-imported module stays
        sys.modules.pop(name, None)
        raise
    finally:
        sys.path.remove(parent)
    return module


def _user_line(exc: BaseException, path: Path) -> str:
    """The last line of `path` in `exc`'s traceback ("?" when the model file is not in it)."""
    import traceback

    lines = [fs.lineno for fs in traceback.extract_tb(exc.__traceback__) if Path(fs.filename) == path]
    return str(lines[-1]) if lines else "?"


def parse_params(items: list[str]) -> dict[str, Any]:
    """``name=value`` pairs; values are JSON literals (Python's True/False/None are accepted too)."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ModelError(f"-p {item!r}: expected name=value, for example -p n=5")
        name, raw = item.split("=", 1)
        alias = {"True": "true", "False": "false", "None": "null"}
        try:
            value = json.loads(alias.get(raw, raw))
        except json.JSONDecodeError:
            raise ModelError(f"-p {name}={raw}: the value is not a JSON literal (strings need quotes: "
                             f"-p {name}='\"{raw}\"')") from None
        out[name.strip()] = value
    return out


def _check_expect(expect: Any, where: str) -> Any:
    if expect is None or expect == "verified":
        return expect
    if isinstance(expect, str) and expect in KINDS:
        return [expect]
    if isinstance(expect, (list, tuple)) and all(k in KINDS for k in expect):
        return list(expect)
    raise ModelError(f"{where}: EXPECT must be \"verified\" or a list of kinds from {list(KINDS)}, got {expect!r}")


def _fit(name: str, value: Any, hint: Any, where: str) -> Any:
    if hint is inspect.Parameter.empty or hint is Any:
        return value
    origin = typing.get_origin(hint)
    ok: bool
    if hint is bool:
        ok = isinstance(value, bool)
    elif hint is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif hint is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif hint is str:
        ok = isinstance(value, str)
    elif origin in (list, tuple) or hint in (list, tuple):
        ok = isinstance(value, list)
        value = tuple(value) if ok and (origin is tuple or hint is tuple) else value
    else:
        return value
    if not ok:
        raise ModelError(f"{where}: parameter {name}={value!r} does not fit its type "
                         f"{getattr(hint, '__name__', hint)} in model()")
    return value


def load_model(path: Path, params: dict[str, Any], **options: Any) -> tuple[CompiledProgram, ModelFile, dict]:
    """Load and compile one model file: (program, declarations, the parameters used). `options` go to
    `compile_program` (``max_bthread_states``, ...); Python models go through the compile cache."""
    if path.suffix == ".json":
        if params:
            raise ModelError(f"{path}: a JSON model takes no parameters, got {sorted(params)}")
        program, expect = load_json_model(path)
        return program, ModelFile(path, _check_expect(expect, str(path)), program.strategy), {}
    model = compile_model(path, params, **options)
    return model.program, model.decl, model.used


def compile_model(path: Path, params: dict[str, Any], *, phase: Callable[[str], None] | None = None,
                  **options: Any) -> CompiledModel:
    """Import a Python model, call ``model(**params)`` and compile it, or take its tables from the compile
    cache when they are there for exactly these inputs. `options` go to `compile_program` (its `progress`
    callback is called only on a miss); `phase` is told "importing", "model()" and "compiling" as each
    begins (what a time limit interrupted). What the model's code prints goes to stderr, so that stdout
    keeps only bpverify's output (``--format json``)."""
    with contextlib.redirect_stdout(sys.stderr):
        with tracking() as reads:
            bprogram, decl, used = load_bprogram(path, params, phase)
        if phase is not None:
            phase("compiling")
        settings = {"max_bthread_states": DEFAULT_MAX_BTHREAD_STATES, "strategy": decl.strategy,
                    **{k: v for k, v in options.items() if k not in _RUN_ONLY}}
        if settings.get("step_seconds") == STEP_SECONDS:  # the default: the same entry as without the option
            del settings["step_seconds"]
        program, hit = cached_compile(path, used, lambda: compile_program(bprogram, strategy=decl.strategy,
                                                                          **options),
                                      settings=settings, reads=reads)
    return CompiledModel(program, bprogram, decl, used, hit, source_key(path, used, settings))


def json_source(path: Path) -> str:
    """What a certificate names as the source of a JSON model: a hash of its resolved path and bytes."""
    return hashlib.sha256(str(path.resolve()).encode() + b"\0" + path.read_bytes()).hexdigest()


def load_bprogram(path: Path, params: dict[str, Any],
                  phase: Callable[[str], None] | None = None) -> tuple[BProgram, ModelFile, dict]:
    """Import a Python model and call ``model(**params)``: (b-program, declarations, parameters used).
    `phase` is told "importing" and "model()" as each begins."""
    if phase is not None:
        phase("importing")
    module = _import(path)
    fn = getattr(module, "model", None)
    title = path.stem  # a BPpy program's name
    if not callable(fn) and "bppy" in sys.modules:
        fn, title = from_bppy.entry(module, path) or (None, title)
    if not callable(fn):
        raise ModelError(f"{path}: a model module defines model(**params) -> BProgram")
    sig = inspect.signature(fn)
    try:
        hints = typing.get_type_hints(fn)
    except Exception:  # noqa: BLE001 - unresolvable annotations: take values as given
        hints = {}
    used = {}
    for name, value in params.items():
        if name not in sig.parameters:
            raise ModelError(f"{path}: model() has no parameter {name!r}; it takes "
                             f"{list(sig.parameters) or 'no parameters'}")
        used[name] = _fit(name, value, hints.get(name, sig.parameters[name].annotation), str(path))
    strategy = getattr(module, "STRATEGY", None)
    if strategy not in (None, "all", "priority"):
        raise ModelError(f"{path}: STRATEGY must be \"all\" or \"priority\", got {strategy!r}")
    expect = _check_expect(getattr(module, "EXPECT", None), str(path))
    if phase is not None:
        phase("model()")
    try:
        bprogram = fn(**used)
    except BPError as exc:
        raise ModelError(f"{path}: model() failed: {exc}") from None
    except (Exception, SystemExit) as exc:
        raise ModelError(f"{path}:{_user_line(exc, path)}: model() raised {type(exc).__name__}: {exc}") from None
    if from_bppy.is_bppy_program(bprogram):
        try:
            bprogram = from_bppy.from_bprogram(bprogram, title)
        except BPError as exc:
            raise ModelError(f"{path}: {exc}") from None
    if not isinstance(bprogram, BProgram):
        raise ModelError(f"{path}: model() must return a BProgram, got {type(bprogram).__name__}")
    if not bprogram.bthreads:
        shown = ", ".join(f"{k}={json.dumps(v)}" for k, v in used.items())
        raise ModelError(f"{path}: model({shown}) returned a program with no b-threads")
    return bprogram, ModelFile(path, expect, strategy, _symmetry(module, used, path)), used


def _symmetry(module: Any, params: dict, path: Path) -> tuple:
    """The generators a model's ``symmetry(**params)`` returns (none when it defines no symmetry)."""
    fn = getattr(module, "symmetry", None)
    if fn is None:
        return ()
    try:
        gens = tuple(fn(**params))
    except Exception as exc:  # noqa: BLE001
        raise ModelError(f"{path}:{_user_line(exc, path)}: symmetry() raised {type(exc).__name__}: {exc}") from None
    for k, g in enumerate(gens):
        if not (callable(g) or isinstance(g, dict)):
            raise ModelError(f"{path}: symmetry() generator {k} must be a dict or a function of a name, "
                             f"got {type(g).__name__}")
    return gens
