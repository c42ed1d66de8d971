"""`bpverify export --to dot|graphml`: the b-threads' LTSs and the product, read back (networkx's GraphML reader,
a small dot parser) and counted against hand-derived numbers; a counterexample's steps highlighted."""

import json
import re

import networkx as nx
import pytest
from helpers import ROOT

from bpverify.cli import main

MODELS = ROOT / "models"
NODE = re.compile(r'^\s*"((?:[^"\\]|\\.)*)" \[(.*)\];$')
EDGE = re.compile(r'^\s*"((?:[^"\\]|\\.)*)" -> "((?:[^"\\]|\\.)*)" \[(.*)\];$')


def export(capsys, *argv):
    code = main(["export", *map(str, argv)])
    out = capsys.readouterr()
    return code, out.out, out.err


def parse_dot(text: str) -> tuple[dict, list, int]:
    """(nodes: id -> attributes text, edges: (from, to, attributes text), clusters) of our dot output."""
    nodes, edges = {}, []
    for line in text.splitlines():
        if m := EDGE.match(line):
            edges.append(m.groups())
        elif m := NODE.match(line):
            nodes[m.group(1)] = m.group(2)
    assert text.startswith("digraph ") and text.rstrip().endswith("}")
    return nodes, edges, text.count("subgraph ")


def test_bthreads_as_dot_clusters(capsys):
    """two_taps: pour(hot, 3) and pour(cold, 3) have 4 states and 3 steps each, alternate 2 and 2."""
    code, out, _ = export(capsys, MODELS / "two_taps.py", "--to", "dot")
    nodes, edges, clusters = parse_dot(out)
    assert code == 0 and (len(nodes), len(edges), clusters) == (10, 8, 3)
    assert sum("dashed" in a for _, _, a in edges) == 2  # alternate only waits for its events
    assert sum("doublecircle" in a for a in nodes.values()) == 3  # one initial state per b-thread


def test_bthreads_as_graphml(tmp_path, capsys):
    out = tmp_path / "taps.graphml"
    assert export(capsys, MODELS / "two_taps.py", "--to", "graphml", "-o", out)[0] == 0
    g = nx.read_graphml(out, force_multigraph=True)
    assert (g.number_of_nodes(), g.number_of_edges()) == (10, 8)
    assert {a["bthread"] for _, a in g.nodes(data=True)} == {"pour(Event('hot'),3)", "pour(Event('cold'),3)",
                                                           "alternate"}
    assert g.nodes["2:0"]["wait_for"] == "hot" and g.nodes["2:0"]["block"] == "cold"


@pytest.mark.parametrize("model, params, counts", [
    ("two_taps.py", [], (7, 6)),  # hot, cold, hot, cold, hot, cold: one path
    ("philosophers.py", ["-p", "n=3"], (26, None)),  # 3**n - 1 states
])
def test_product_counts(tmp_path, capsys, model, params, counts):
    main(["check", str(MODELS / model), *params, "--format", "json"])
    checked = json.loads(capsys.readouterr().out)["results"][0]
    out = tmp_path / "p.graphml"
    assert export(capsys, MODELS / model, *params, "--to", "graphml", "--product", "-o", out)[0] == 0
    g = nx.read_graphml(out, force_multigraph=True)
    states, transitions = counts
    assert g.number_of_nodes() == states == checked["states"]
    assert g.number_of_edges() == (transitions or checked["transitions"])
    assert sum(a["initial"] for _, a in g.nodes(data=True)) == 1
    assert sum(a["deadlock"] for _, a in g.nodes(data=True)) == (1 if model == "philosophers.py" else 0)


def test_counterexample_highlighted(tmp_path, capsys):
    """The philosophers' deadlock (n = 3): three takes. In the product, its 3 edges and 4 states; in the
    b-threads, each take moves a philosopher and a fork: 6 local steps."""
    report = tmp_path / "report.json"
    main(["check", str(MODELS / "philosophers.py"), "-p", "n=3", "--format", "json"])
    report.write_text(capsys.readouterr().out)
    trace = json.loads(report.read_text())["results"][0]["violations"][0]["trace"]
    assert len(trace) == 3
    code, out, _ = export(capsys, MODELS / "philosophers.py", "-p", "n=3", "--to", "dot", "--product",
                          "--trace", report)
    nodes, edges, _ = parse_dot(out)
    assert code == 0 and sum("color=red" in a for _, _, a in edges) == len(trace)
    assert sum("color=red" in a for a in nodes.values()) == len(trace) + 1
    assert [re.search(r'label="([^"]*)"', a).group(1) for _, _, a in edges if "red" in a] == trace
    code, out, _ = export(capsys, MODELS / "philosophers.py", "-p", "n=3", "--to", "graphml", "--trace", report,
                          "--violation", "deadlock")
    g = nx.parse_graphml(out, force_multigraph=True)
    assert sum(a["highlight"] for *_, a in g.edges(data=True)) == 2 * len(trace)


@pytest.mark.parametrize("argv, message", [
    (["philosophers.py", "-p", "n=6", "--to", "dot", "--product", "--max-states", "100"],
     "has more than 100 states"),
    (["two_taps.py", "--to", "dot", "--trace", "{report}"], "is not an event of two-taps"),
    (["philosophers.py", "-p", "n=3", "--to", "dot", "--trace", "{report}", "--violation", "assertion"],
     "no violation 'assertion'"),
    (["philosophers.py", "-p", "n=3", "--to", "dot", "--trace", "{missing}"], "No such file"),
    (["two_taps.py", "-o", "{missing}/x.json"], "No such file or directory"),
])
def test_errors_are_one_line(tmp_path, capsys, argv, message):
    report = tmp_path / "report.json"
    main(["check", str(MODELS / "philosophers.py"), "-p", "n=3", "--format", "json"])
    report.write_text(capsys.readouterr().out)
    argv = [str(MODELS / argv[0])] + [a.format(report=report, missing=tmp_path / "missing") for a in argv[1:]]
    code, out, err = export(capsys, *argv)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1 and not out
