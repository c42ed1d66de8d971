"""docs/TUTORIAL.md runs as written: its ```python blocks that start with `# FILE` are written to a temporary
folder, and every `$ bpverify ...` line of its ```console blocks is run there, its output compared with the
lines shown under it (times aside) and its exit code with the `# exit N` comment (0 without one)."""

import re
import shlex

import networkx as nx
import pytest
from helpers import ROOT

from bpverify.cli import main

TUTORIAL = ROOT / "docs" / "TUTORIAL.md"
BLOCK = re.compile(r"^```(\w+)\n(.*?)^```$", re.M | re.S)
SECONDS = re.compile(r"\d+\.\d\d s\b")


def blocks(kind: str) -> list[str]:
    return [body for k, body in BLOCK.findall(TUTORIAL.read_text(encoding="utf-8")) if k == kind]


def commands() -> list[tuple[str, list[str]]]:
    """(command line, the output lines shown under it), in order."""
    out: list[tuple[str, list[str]]] = []
    for body in blocks("console"):
        for line in body.splitlines():
            if line.startswith("$ "):
                out.append((line[2:], []))
            else:
                out[-1][1].append(line)
    return out


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("tutorial")
    for body in blocks("python"):
        first = body.splitlines()[0]
        if m := re.match(r"# (\S+\.py)\b", first):
            (d / m.group(1)).write_text(body, encoding="utf-8")
    return d


def test_the_tutorial_has_its_steps():
    assert len(commands()) >= 4 and "## Fly it" in TUTORIAL.read_text(encoding="utf-8")


def run_line(folder, line: str, capsys) -> tuple[int, str]:
    """Run one `$ bpverify ...` line in `folder` (a final `> FILE` writes the output there): (exit code, output)."""
    words = shlex.split(line, comments=True)
    target = None
    if ">" in words:
        target = words[words.index(">") + 1]
        words = words[:words.index(">")]
    assert words[0] == "bpverify"
    code = main(words[1:])
    out = capsys.readouterr().out
    if target:
        (folder / target).write_text(out, encoding="utf-8")
        out = ""
    return code, out


@pytest.mark.parametrize("line, shown", commands(), ids=[c for c, _ in commands()])
def test_command(folder, monkeypatch, capsys, line, shown):
    monkeypatch.chdir(folder)
    code, out = run_line(folder, line, capsys)
    assert code == (int(m.group(1)) if (m := re.search(r"#\s*exit (\d)", line)) else 0), out
    assert SECONDS.sub("S", out).splitlines() == [SECONDS.sub("S", s) for s in shown]


def test_what_the_tutorial_says_of_the_flights(folder, monkeypatch, capsys):
    """The flight log, plot and page exist; the replayed counterexample's events are the report's trace."""
    import json

    monkeypatch.chdir(folder)
    for line, _ in commands():
        run_line(folder, line, capsys)
    assert (folder / "flight.png").stat().st_size > 1000 and "<canvas" in (folder / "flight.html").read_text()
    trace = json.loads((folder / "broken.json").read_text())["results"][0]["violations"][0]["trace"]
    rows = [json.loads(r) for r in (folder / "crash" / "flight.jsonl").read_text().splitlines()]
    assert [r["event"] for r in rows if r["type"] == "step"] == trace[:7] and rows[-1]["outcome"] == "collision"


def test_what_the_tutorial_says_of_the_drawings(folder, monkeypatch, capsys):
    """deadlock.dot: the check's 12 states and 20 transitions, the two steps of the trace in red; tools.graphml:
    three states per robot, five per tool."""
    monkeypatch.chdir(folder)
    for line, _ in commands():
        run_line(folder, line, capsys)
    dot = (folder / "deadlock.dot").read_text()
    edges = [line for line in dot.splitlines() if " -> " in line]
    nodes = [line for line in dot.splitlines() if re.match(r'\s*"s\d+" \[', line)]
    assert (len(nodes), len(edges)) == (12, 20)
    assert [re.search(r'label="([^"]*)"', e).group(1) for e in edges if "red" in e] == \
        ["grab('a','hammer')", "grab('b','saw')"]
    g = nx.read_graphml(folder / "tools.graphml", force_multigraph=True)
    per = {}
    for _, a in g.nodes(data=True):
        per[a["bthread"]] = per.get(a["bthread"], 0) + 1
    assert per == {"robot('a','hammer','saw')": 3, "robot('b','saw','hammer')": 3, "tool('hammer')": 5,
                   "tool('saw')": 5}
