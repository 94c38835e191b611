"""Layering rules, checked on the source: every import statement of a module,
function-local ones included, collected with ast (nothing is imported)."""

import ast
from pathlib import Path

import dnacd

PKG = Path(dnacd.__file__).parent

# The controllers are pure computation: no processes, threads, signals, event
# loop or MAVLink (the learner they are given does the background work).
CONTROL_FORBIDDEN = ("multiprocessing", "signal", "threading", "asyncio", "pymavlink")
# The training data and the cores run anywhere (inline, thread, worker): pure too.
TRAINING_PURE = ("jobs.py", "core_numpy.py", "core_torch.py", "backends.py", "apply.py")


def module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def package_of(path: Path) -> str:
    return module_name(path) if path.name == "__init__.py" else module_name(path).rpartition(".")[0]


def imports_of(path: Path, package: str | None = None) -> set[str]:
    """Absolute names of every module the file imports (relative imports
    resolved against ``package``, by default the file's own)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = package or package_of(path)
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)  # `from pkg import module`
    return out


def hits(names: set[str], forbidden) -> list[str]:
    return sorted(n for n in names if any(n == f or n.startswith(f + ".") for f in forbidden))


def test_the_collector_sees_function_local_and_relative_imports(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("from .base import Health\n\ndef f():\n    import threading\n    from asyncio import sleep\n")
    names = imports_of(probe, "dnacd.control")
    assert {"dnacd.control.base", "threading", "asyncio"} <= names
    assert hits(names, CONTROL_FORBIDDEN) == ["asyncio", "asyncio.sleep", "threading"]


def test_control_imports_no_process_thread_signal_asyncio_or_mavlink():
    files = sorted((PKG / "control").rglob("*.py"))
    assert len(files) >= 6
    bad = {module_name(p): hits(imports_of(p), CONTROL_FORBIDDEN) for p in files}
    assert {m: h for m, h in bad.items() if h} == {}


def test_control_imports_nothing_of_dnacd_outside_control():
    bad = {}
    for p in sorted((PKG / "control").rglob("*.py")):
        names = [n for n in imports_of(p) if n.startswith("dnacd.") and not n.startswith("dnacd.control")]
        if names:
            bad[module_name(p)] = sorted(names)
    assert bad == {}


def test_training_data_and_cores_are_pure():
    bad = {}
    for name in TRAINING_PURE:
        p = PKG / "training" / name
        h = hits(imports_of(p), CONTROL_FORBIDDEN)
        if h:
            bad[name] = h
    assert bad == {}


def test_no_import_cycle_in_dnacd_training():
    files = {module_name(p): p for p in (PKG / "training").glob("*.py")}
    graph = {m: {n for n in imports_of(p) if n in files and n != m} for m, p in files.items()}
    done, on_path = set(), []

    def visit(m):
        if m in on_path:
            raise AssertionError("import cycle: " + " -> ".join(on_path[on_path.index(m):] + [m]))
        if m in done:
            return
        on_path.append(m)
        for n in sorted(graph[m]):
            visit(n)
        on_path.pop()
        done.add(m)

    for m in sorted(graph):
        visit(m)
    assert "dnacd.training.jobs" in graph
