"""Certificates (`check --certify`) and `bpverify recheck`: confirmed as written, rejected (exit 2, naming what
failed) once the model changed or any field of the evidence was altered."""

import ast
import base64
import copy
import io
import json
import shutil
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT
from hypothesis import HealthCheck, given, settings
from programs import lts_docs, naive_explore

from bpverify.cli import main
from bpverify.recheck import Rejected, recheck_file

# Verified under priority (the costs make the system go a, then b: done), with a hot state on the way; under
# strategy all, `c` loops forever while t0 is hot.
PRIORITY_DOC = {"format": "bpverify-lts/1", "name": "prio", "events": ["a", "b", "c"], "strategy": "priority",
                "expect": "verified", "bthreads": [
                    {"name": "t0", "states": [{"request": ["a", "c"], "next": {"a": 1, "c": 0}, "hot": True,
                                               "cost": {"a": 1.0, "c": 2.0}},
                                              {"request": ["b"], "next": {"b": 2}, "hot": True},
                                              {}]}]}


def _certify(tmp_path: Path, *models: str, engine: str = "explicit") -> Path:
    out = tmp_path / "certs"
    assert main(["check", *models, "--certify", str(out), "--engine", engine]) == 0
    return out


def _one(folder: Path) -> Path:
    (cert,) = folder.glob("*.cert.json")
    return cert


def _decode(text: str) -> np.ndarray:
    return np.load(io.BytesIO(zlib.decompress(base64.b64decode(text))))


def _encode(a: np.ndarray) -> str:
    buf = io.BytesIO()
    np.save(buf, a)
    return base64.b64encode(zlib.compress(buf.getvalue())).decode()


@pytest.fixture(scope="module")
def priority_cert(tmp_path_factory) -> tuple[Path, dict]:
    tmp = tmp_path_factory.mktemp("prio")
    model = tmp / "prio.json"
    model.write_text(json.dumps(PRIORITY_DOC))
    cert = _one(_certify(tmp, str(model)))
    return cert, json.loads(cert.read_text())


def test_certify_and_recheck_models(tmp_path, capsys):
    folder = _certify(tmp_path, str(ROOT / "models" / "two_taps.py"), str(ROOT / "models" / "tictactoe.py"),
                      str(ROOT / "models" / "broken_battery.py"))
    assert len(list(folder.glob("*.cert.json"))) == 2  # verified models only
    capsys.readouterr()
    assert main(["recheck", str(folder)]) == 0
    assert "2 of 2 certificates confirmed" in capsys.readouterr().out


def test_recheck_of_nothing_is_an_error(tmp_path, capsys):
    assert main(["recheck", str(tmp_path)]) == 2
    assert "no certificates" in capsys.readouterr().err


def test_a_changed_model_is_rejected(tmp_path):
    """A Python model edited after certification (in a process of its own: editing a module this process
    imported would keep its compile cache from storing anything more), and a JSON model edited."""
    model = tmp_path / "two_taps.py"
    shutil.copy(ROOT / "models" / "two_taps.py", model)
    script = (f"import pathlib, sys; from bpverify.cli import main; m = pathlib.Path({str(model)!r}); "
              f"assert main(['check', str(m), '--certify', {str(tmp_path / 'py')!r}]) == 0; "
              "m.write_text(m.read_text().replace('times: int = 3', 'times: int = 4')); "
              f"sys.exit(main(['recheck', {str(tmp_path / 'py')!r}]))")
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert run.returncode == 2 and "REJECTED — source" in run.stdout, run.stdout + run.stderr
    doc = tmp_path / "prio.json"
    doc.write_text(json.dumps(PRIORITY_DOC))
    folder = _certify(tmp_path, str(doc))
    doc.write_text(json.dumps({**PRIORITY_DOC, "name": "renamed"}))
    with pytest.raises(Rejected, match="source"):
        recheck_file(_one(folder))


def _tampered(doc: dict) -> list[tuple[str, dict]]:
    """Every field of a certificate of PRIORITY_DOC altered (each must be rejected)."""
    out = []

    def alter(what, fn):
        d = copy.deepcopy(doc)
        fn(d)
        out.append((what, d))

    ev = doc["passes"][0]["evidence"][0]
    rows = _decode(ev["rows"])
    alter("format", lambda d: d.update(format="bpverify-certificate/0"))
    alter("model", lambda d: d.update(model=str(ROOT / "models" / "two_taps.py")))
    alter("params", lambda d: d.update(params={"n": 1}))
    alter("name", lambda d: d.update(name="other"))
    alter("source", lambda d: d.update(source="0" * 64))
    alter("tables", lambda d: d.update(tables="0" * 64))
    alter("engine", lambda d: d.update(engine="symbolic"))
    alter("properties", lambda d: d.update(properties=["deadlock", "liveness", "safety", "fairness"]))
    alter("properties cover", lambda d: d["passes"].pop())
    alter("strategy", lambda d: d["passes"][-1].update(strategy="all"))
    alter("pass properties", lambda d: d["passes"][0].update(properties=["deadlock", "liveness", "safety"]))
    alter("evidence kind", lambda d: d["passes"][-1]["evidence"][0].update(kind="invariant"))
    alter("states", lambda d: d["passes"][-1]["evidence"][0].update(states=99))
    alter("rows: dropped", lambda d: d["passes"][-1]["evidence"][0].update(rows=_encode(rows[1:]),
                                                                           states=len(rows) - 1))
    alter("rows: out of range", lambda d: d["passes"][-1]["evidence"][0].update(rows=_encode(rows + 7)))
    alter("rows: not base64", lambda d: d["passes"][-1]["evidence"][0].update(rows="!!"))
    ranks = ev.get("rankings") or doc["passes"][-1]["evidence"][0]["rankings"]
    alter("rankings: flat", lambda d: d["passes"][-1]["evidence"][0].update(
        rankings={k: _encode(np.zeros_like(_decode(v))) for k, v in ranks.items()}))
    alter("rankings: missing", lambda d: d["passes"][-1]["evidence"][0].update(rankings={}))
    return out


def test_every_tampered_field_is_rejected(priority_cert, tmp_path):
    cert, doc = priority_cert
    assert recheck_file(cert).summary.startswith("explicit")
    for what, bad in _tampered(doc):
        f = tmp_path / "x.cert.json"
        f.write_text(json.dumps(bad))
        with pytest.raises(Rejected):
            recheck_file(f)
        assert what  # (named in the failure above when it does not raise)


def test_rejections_name_what_failed(priority_cert, tmp_path, capsys):
    _, doc = priority_cert
    bad = copy.deepcopy(doc)
    bad["passes"][-1]["strategy"] = "all"  # under all, c loops while t0 is hot: the ranking cannot decrease
    (tmp_path / "a.cert.json").write_text(json.dumps(bad))
    capsys.readouterr()
    assert main(["recheck", str(tmp_path)]) == 2
    out = capsys.readouterr().out
    assert "REJECTED" in out and "ranking of t0 does not decrease" in out


def test_symbolic_certificates(tmp_path, capsys):
    folder = _certify(tmp_path, str(ROOT / "models" / "two_taps.py"), str(ROOT / "models" / "hot_cold.py"),
                      engine="both")
    capsys.readouterr()
    assert main(["recheck", str(folder)]) == 0
    assert "both: " in capsys.readouterr().out
    cert = sorted(folder.glob("two_taps*"))[0]
    doc = json.loads(cert.read_text())
    item = next(e for e in doc["passes"][0]["evidence"] if e["kind"] == "invariant")
    for smt2 in ("true", "(= x_0 #b00)", "(bvadd x_0"):  # not excluding bad states; not inductive; no formula
        bad = copy.deepcopy(doc)
        next(e for e in bad["passes"][0]["evidence"] if e["kind"] == "invariant")["safe"][0]["smt2"] = smt2
        cert.write_text(json.dumps(bad))
        with pytest.raises(Rejected):
            recheck_file(cert)
    assert item["safe"]


def test_recheck_imports_no_engine():
    tree = ast.parse((ROOT / "bpverify" / "recheck.py").read_text())
    imported = {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not any("explorer" in m or m in (".kernel", "kernel") for m in imported), imported


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(lts_docs(max_threads=3, max_states=3))
def test_random_programs_certify_exactly_when_verified(tmp_path_factory, doc):
    """A certificate is written exactly when the naive search finds nothing, and it always rechecks."""
    tmp = tmp_path_factory.mktemp("rnd")
    model = tmp / "m.json"
    model.write_text(json.dumps(doc))
    out = tmp / "certs"
    main(["check", str(model), "--certify", str(out)])
    verified = not naive_explore(doc)["kinds"]
    certs = list(out.glob("*.cert.json")) if out.exists() else []
    assert bool(certs) == verified
    for c in certs:
        recheck_file(c)
