"""The layer contract, read from the source: imports go one way and never in a circle.

runtime < hw_io < simulation < design < chairpilot (the API, the command line): a module imports
only from its own layer or the ones below, at the top of the file or inside a function alike; and
no chain of imports between the project's modules comes back to where it started.
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("runtime", "hw_io", "simulation", "design", "")  # "" is chairpilot itself
FOLDERS = {"runtime": ROOT / "runtime", "hw_io": ROOT / "hw_io",
           "simulation": ROOT / "simulation", "design": ROOT / "design",
           "": ROOT / "chairpilot"}


def _module_name(layer: str, path: Path) -> str:
    parts = path.relative_to(FOLDERS[layer]).with_suffix("").parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(("chairpilot", *((layer,) if layer else ()), *parts))


def _modules() -> dict[str, Path]:
    return {_module_name(layer, p): p for layer, folder in FOLDERS.items()
            for p in sorted(folder.rglob("*.py"))}


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The project module an imported name refers to (a module, or the module of a name)."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def _imports(module: str, path: Path) -> set[str]:
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[:len(anchor) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            names = [f"{base}.{a.name}" for a in node.names] + [base]
        else:
            continue
        for n in names:
            target = _resolve(n)
            if target and target != module:
                found.add(target)
    return found


GRAPH = {m: _imports(m, p) for m, p in MODULES.items()}


def _layer(module: str) -> int:
    parts = module.split(".")
    name = parts[1] if len(parts) > 1 and parts[1] in LAYERS else ""
    return LAYERS.index(name)


def test_every_package_is_read():
    for name in ("chairpilot.runtime.loop", "chairpilot.hw_io.base", "chairpilot.simulation.harness",
                 "chairpilot.design.control.pid", "chairpilot.api", "chairpilot.commands.simulate"):
        assert name in MODULES, name
    assert GRAPH["chairpilot.api"], "the API imports nothing?"


def test_imports_go_one_way_along_the_layers():
    upward = sorted(f"{m} imports {t}" for m, targets in GRAPH.items() for t in targets
                    if _layer(t) > _layer(m))
    assert upward == [], "\n".join(upward)


def _cycle_from(start: str) -> list[str] | None:
    stack, on_path = [(start, iter(sorted(GRAPH[start])))], [start]
    seen = {start}
    while stack:
        node, children = stack[-1]
        child = next(children, None)
        if child is None:
            stack.pop()
            on_path.pop()
            continue
        if child == start:
            return on_path + [start]
        if child not in seen:
            seen.add(child)
            stack.append((child, iter(sorted(GRAPH[child]))))
            on_path.append(child)
    return None


def test_no_import_cycles():
    cycles = {" -> ".join(c) for m in GRAPH if (c := _cycle_from(m))}
    assert not cycles, "\n".join(sorted(cycles))


def test_the_check_sees_a_cycle_and_an_upward_import():
    """The checks themselves can fail: a made-up graph with a cycle and an upward import."""
    saved = dict(GRAPH)
    try:
        GRAPH["chairpilot.runtime.loop"] = saved["chairpilot.runtime.loop"] | {"chairpilot.api"}
        GRAPH["chairpilot.api"] = saved["chairpilot.api"] | {"chairpilot.runtime.loop"}
        assert _cycle_from("chairpilot.runtime.loop")
        assert _layer("chairpilot.api") > _layer("chairpilot.runtime.loop")
    finally:
        GRAPH.clear()
        GRAPH.update(saved)


def test_every_package_folder_is_installed():
    """pyproject's package list names every folder with an __init__.py (a new subpackage left
    out would be missing from the wheel)."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
                 ["packages"])
    folders = {m for m, p in MODULES.items() if p.name == "__init__.py"}
    assert folders - listed == set()
    assert listed - folders <= {"chairpilot.runtime.data"}  # data only, no __init__.py
