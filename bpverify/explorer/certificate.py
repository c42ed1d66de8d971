"""Certificates of verified checks (`bpverify check --certify DIR`), format ``bpverify-certificate/1``.

One JSON file per verified model (docs/CERTIFICATES.md): what the tables came from (`source`, the compile
cache's key), the tables' hash, the properties, and per pass (strategy, properties) its evidence:

- ``closed-set`` (explicit engines): every reached product state as rows of local states, and for liveness
  one ranking per b-thread with hot states that every hot-to-hot transition decreases;
- ``invariant`` (symbolic engine): Spacer's inductive invariants in SMT-LIB 2 over ``x_i`` (b-thread i's local
  state, a bit-vector), and for hot cycles over the liveness-to-safety product (``x_i``, ``c_i``, ``s``).

Arrays are ``numpy.save`` bytes, zlib-compressed and base64-encoded. `bpverify.recheck` confirms a certificate
without this module or any engine.
"""

from __future__ import annotations

import base64
import hashlib
import io
import json
import zlib
from pathlib import Path

import numpy as np

from ..program import CompiledProgram
from .evidence import rankings
from .result import Exploration

__all__ = ["FORMAT", "encode_array", "certificate", "write_certificate", "certificate_name"]

FORMAT = "bpverify-certificate/1"


def encode_array(a: np.ndarray) -> str:
    """An array as base64 of zlib of its ``.npy`` bytes."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(a), allow_pickle=False)
    return base64.b64encode(zlib.compress(buf.getvalue(), 6)).decode("ascii")


def _evidence(program: CompiledProgram, ex: Exploration) -> list[dict]:
    out = []
    if ex.reached is not None:
        item: dict = {"kind": "closed-set", "states": int(len(ex.reached)), "rows": encode_array(ex.reached)}
        if "liveness" in ex.properties:
            ranks = rankings(program, ex.reached, ex.strategy)
            item["rankings"] = {program.bthreads[i].name: encode_array(r.astype(np.int32 if r.max(initial=0) < 2**31
                                                                                 else np.int64))
                                for i, r in ranks.items()}
        out.append(item)
    if ex.invariants:
        safe = [{"kinds": list(kinds), "smt2": term.sexpr()} for tag, kinds, term in ex.invariants if tag == "safe"]
        live = [{"bthread": program.bthreads[i].name, "smt2": term.sexpr()}
                for tag, i, term in ex.invariants if tag == "no-hot-cycle"]
        out.append({"kind": "invariant", "safe": safe, "no_hot_cycle": live})
    return out


def certificate(model: str, params: dict, source: str, program: CompiledProgram, engine: str,
                explorations: list[list[Exploration]], compile_options: dict) -> dict:
    """The certificate of a verified check: `explorations` holds, per pass, what each engine returned."""
    passes = []
    for runs in explorations:
        ex = runs[0]
        passes.append({"strategy": ex.strategy, "properties": sorted(ex.properties),
                       "evidence": [item for run in runs for item in _evidence(program, run)]})
    return {"format": FORMAT, "model": model, "params": params, "compile": compile_options, "name": program.name,
            "source": source, "tables": program.fingerprint(), "engine": engine,
            "properties": sorted({p for ps in passes for p in ps["properties"]}), "passes": passes}


def certificate_name(model: str, params: dict) -> str:
    """``<model stem>-<8 hex of path and parameters>.cert.json``."""
    tag = hashlib.sha256(json.dumps([model, params], sort_keys=True, default=repr).encode()).hexdigest()[:8]
    return f"{Path(model).stem}-{tag}.cert.json"


def write_certificate(folder: Path, doc: dict) -> Path:
    """Write `doc` into `folder` (made if missing)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / certificate_name(doc["model"], doc["params"])
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return path
