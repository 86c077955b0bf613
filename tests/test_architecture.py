"""The package's layers (docs/architecture.md): core -> effects -> scene -> bed -> model -> engines ->
analysis -> case -> executors -> cli. A module imports only its own layer and those below, there
is no import cycle (function-local imports counted), and only the command line defers imports of
slswf's own modules (to answer --help at once)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from slswf.core.datafiles import folder
from slswf.effects import REGISTRY

PACKAGE = Path(__file__).resolve().parent.parent / "slswf"
LAYERS = [  # (layer, module prefixes), bottom first
    ("core", ["slswf.core", "slswf.casefolder"]),
    ("effects", ["slswf.effects"]),
    ("scene", ["slswf.materials", "slswf.scene"]),
    ("bed", ["slswf.bed"]),
    ("model", ["slswf.model", "slswf.stability", "slswf.deck"]),
    ("engines", ["slswf.engines"]),
    ("analysis", ["slswf.analysis", "slswf.tracks", "slswf.report", "slswf.vtk_series"]),
    ("case", ["slswf.layered", "slswf.case"]),
    ("executors", ["slswf.sweeps", "slswf.sweep_report", "slswf.converge", "slswf.compare", "slswf.hpc"]),
    ("api", ["slswf.api"]),
    ("cli", ["slswf.cli"]),
]
DEFERS_ON_PURPOSE = {"slswf.cli"}  # see its docstring


def modules() -> dict[str, Path]:
    out = {}
    for p in PACKAGE.rglob("*.py"):
        rel = p.relative_to(PACKAGE.parent).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        out[".".join(parts)] = p
    return out


def layer(module: str) -> int:
    best = None
    for i, (_, prefixes) in enumerate(LAYERS):
        for pre in prefixes:
            if module == pre or module.startswith(pre + "."):
                best = i
    if best is None:
        raise AssertionError(f"{module} is in no layer of tests/test_architecture.py: place it")
    return best


def imports(module: str, path: Path, mods: dict[str, Path]) -> list[tuple[str, bool]]:
    """(imported slswf module, inside a function) for every import outside `if TYPE_CHECKING`."""
    tree = ast.parse(path.read_text())
    typing_only = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
                   for n in ast.walk(node)}
    local = {id(n) for node in ast.walk(tree) if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) for n in ast.walk(node)}
    is_pkg = path.name == "__init__.py"
    out = []
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = module.split(".") if is_pkg else module.split(".")[:-1]
            if node.level:
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        for t in targets:
            while t and t not in mods:
                t = t.rpartition(".")[0]
            if t and t != module and t != "slswf" and t.startswith("slswf"):
                out.append((t, id(node) in local))
    return out


GRAPH = {m: imports(m, p, modules()) for m, p in modules().items() if m != "slswf"}


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_imports_go_down_the_layers(module):
    for target, _ in GRAPH[module]:
        assert layer(target) <= layer(module), (f"{module} ({LAYERS[layer(module)][0]}) imports {target} "
                                                f"({LAYERS[layer(target)][0]}), a layer above it")


def test_no_import_cycle():
    edges = {m: {t for t, _ in ts} for m, ts in GRAPH.items()}
    index, low, stack, on, cycles, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_engines_are_used_through_their_package():
    """Outside slswf/engines/ only `slswf.engines` itself is imported (its protocol, registry and
    exports); inside, an engine imports the shared modules and its own subpackage, not another
    engine."""
    shared = {"slswf.engines", "slswf.engines.base", "slswf.engines.records", "slswf.engines.driver"}
    for module, targets in GRAPH.items():
        for t, _ in targets:
            if not t.startswith("slswf.engines"):
                continue
            if not module.startswith("slswf.engines"):
                assert t == "slswf.engines", f"{module} reaches into {t}: use what slswf.engines exports"
            elif module not in shared and t not in shared:
                own = module.split(".")[:3]
                assert t.split(".")[:3] == own, f"{module} imports another engine's {t}"


def test_no_function_local_imports_of_our_own_modules():
    for module, targets in GRAPH.items():
        if module in DEFERS_ON_PURPOSE:
            continue
        local = [t for t, inside in targets if inside]
        assert not local, f"{module} imports {local} inside a function: import at the top (layers keep it acyclic)"


@pytest.mark.parametrize("name", list(REGISTRY))
def test_an_effect_is_one_module_and_one_fragment(name):
    assert (PACKAGE / "effects" / f"{name}.py").exists()
    assert (folder("fixes") / f"{name}.lmp").exists(), f"effect {name!r} has no fragment fixes/{name}.lmp"


def test_every_subpackage_is_installed():
    """pyproject.toml lists the packages explicitly (three of them are data folders mapped from
    the repository root): a new subpackage must be listed, or `pip install .` leaves it out."""
    import tomllib

    listed = set(tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    for init in PACKAGE.rglob("__init__.py"):
        name = ".".join(init.parent.relative_to(PACKAGE.parent).parts)
        assert name in listed, f"{name} is not in pyproject.toml [tool.setuptools] packages"
