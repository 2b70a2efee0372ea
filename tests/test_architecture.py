"""The package's layers (``.importlinter``) and the absence of import cycles.

Both count every import statement, those inside functions and conditionals too
(grimp reads the whole syntax tree of every module).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parent.parent


def strongly_connected(nodes, edges):
    """Tarjan's strongly connected components of a directed graph (iterative)."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = [0]
    for root in nodes:
        if root in index:
            continue
        work = [(root, iter(sorted(edges.get(root, ()))))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(edges.get(w, ())))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    out.append(sorted(comp))
    return out


def test_strongly_connected_finds_a_planted_cycle():
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"e"}}
    comps = {tuple(c) for c in strongly_connected(sorted(edges), edges)}
    assert ("a", "b", "c") in comps and ("d",) in comps


def test_no_import_cycles_among_the_package_modules():
    graph = grimp.build_graph("radiosity_usd", cache_dir=None)
    modules = sorted(graph.modules)
    edges = {m: graph.find_modules_directly_imported_by(m) for m in modules}
    cycles = [c for c in strongly_connected(modules, edges) if len(c) > 1]
    cycles += [[m] for m in modules if m in edges[m]]
    assert not cycles, f"import cycles: {cycles}"


def test_the_import_contracts_are_kept():
    # in a process of its own: import-linter configures logging, which the other tests use
    script = ("import sys; from importlinter.cli import lint_imports; "
              f"sys.exit(lint_imports(config_filename={str(ROOT / '.importlinter')!r}, no_cache=True, no_logo=True))")
    run = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    assert " 0 broken" in run.stdout, run.stdout


@pytest.mark.parametrize("contract", ["layers", "pxr", "numba", "base"])
def test_every_contract_is_declared(contract):
    text = (ROOT / ".importlinter").read_text()
    assert f"[importlinter:contract:{contract}]" in text
