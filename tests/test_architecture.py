"""The layering of docs/architecture.md, checked on the source: no import cycles, no import from a lower layer up,
and imports inside functions only where they carry a reason.

The checks parse every module of ``src/icpslam`` (nothing is imported), so a violation names the file and line.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "icpslam"

# Each top-level package or module of icpslam and its layer; a module may import only from its own layer or below.
LAYERS: dict[str, int] = {
    "__init__": 0, "errors": 0, "config": 0, "outputs": 0, "geometry": 0, "data": 0, "console": 0,
    "datasets": 1,
    "spatial": 2, "eval": 2, "sim": 2, "viz": 2,
    "registration": 3, "mapping": 3, "posegraph": 3,
    "slam2d": 4, "slam3d": 4, "fastslam": 4, "multirobot": 4,
    "runs": 5, "ros": 5,
    "demo": 6, "experiments": 6, "report": 6, "config_reference": 6,
    "cli": 7,
}  # fmt: skip

# Imports that may stay inside a function, with the reason: optional or slow third-party packages, and the CLI's
# command modules (``icpslam --help`` imports every command module, which must not pull in the whole package).
LAZY_PACKAGES = ("matplotlib", "rerun", "open3d", "selenium", "small_gicp", "kiss_icp", "cv2", "pypcd4", "evo")
REASON_WORDS = ("lazy", "start-up", "startup", "registers", "optional")


def _modules() -> dict[str, Path]:
    out = {}
    for p in SRC.rglob("*.py"):
        parts = list(p.relative_to(SRC.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


MODULES = _modules()


def _layer(module: str) -> int:
    parts = module.split(".")
    key = parts[1] if len(parts) > 1 else "__init__"
    return LAYERS[key]


def _resolve(current: str, node: ast.Import | ast.ImportFrom) -> list[str]:
    """The icpslam modules an import statement names (a ``from pkg import name`` of a submodule counts as it)."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:
            pkg = current.split(".")
            if not MODULES[current].name == "__init__.py":
                pkg = pkg[:-1]
            pkg = pkg[: len(pkg) - (node.level - 1)]
            base = ".".join(pkg + ([base] if base else []))
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
    out = []
    for name in names:
        while name and name not in MODULES and "." in name:
            name = name.rsplit(".", 1)[0]
        if name in MODULES and name != current:
            out.append(name)
    return out


def _module_imports(mod: str, path: Path) -> list[tuple[str, int, str, bool, str]]:
    lines = path.read_text().splitlines()
    tree = ast.parse("\n".join(lines))
    typing_only = {
        id(n)
        for block in ast.walk(tree)
        if isinstance(block, ast.If) and "TYPE_CHECKING" in ast.unparse(block.test)
        for n in ast.walk(block)
    }
    rows = []
    todo: list[tuple[ast.AST, bool]] = [(tree, False)]
    while todo:
        node, in_function = todo.pop()
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.Import, ast.ImportFrom)) and id(child) not in typing_only:
                for target in _resolve(mod, child):
                    rows.append((mod, child.lineno, target, in_function, lines[child.lineno - 1]))
            todo.append((child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))))
    return rows


def _imports() -> list[tuple[str, int, str, bool, str]]:
    """(module, line, imported module, inside a function, source line) for every icpslam import."""
    return [row for mod, path in MODULES.items() for row in _module_imports(mod, path)]


IMPORTS = _imports()


def test_every_module_has_a_layer() -> None:
    unknown = {m for m in MODULES if (m.split(".")[1] if "." in m else "__init__") not in LAYERS}
    assert not unknown, f"modules outside the layer map (add them to LAYERS and docs/architecture.md): {unknown}"


def test_no_import_from_a_lower_layer_up() -> None:
    up = [
        f"{MODULES[m].relative_to(SRC.parent)}:{line}: {m} (layer {_layer(m)}) imports {t} (layer {_layer(t)})"
        for m, line, t, _, _ in IMPORTS
        if _layer(t) > _layer(m)
    ]
    assert not up, "imports that run from a lower layer up:\n" + "\n".join(up)


def test_no_import_cycles() -> None:
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for m, _, t, _, _ in IMPORTS:
        graph[m].add(t)
    # Tarjan's strongly connected components: any component of more than one module is a cycle.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def connect(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            connect(v)
    assert not cycles, f"import cycles: {cycles}"


def test_function_level_imports_carry_a_reason() -> None:
    """An icpslam import inside a function hides the module graph: only the CLI's command modules (start-up time)
    and imports whose line says why (lazy / start-up / registers ...) may do it."""
    hidden = [
        f"{MODULES[m].relative_to(SRC.parent)}:{line}: {src.strip()}"
        for m, line, _, inside, src in IMPORTS
        if inside and not m.startswith("icpslam.cli") and not any(w in src for w in REASON_WORDS)
    ]
    assert not hidden, "function-level imports without a reason:\n" + "\n".join(sorted(set(hidden)))


@pytest.mark.parametrize("package", sorted(p for p in LAYERS if (SRC / p).is_dir()))
def test_package_docstrings_say_what_the_package_is(package: str) -> None:
    doc = ast.get_docstring(ast.parse((SRC / package / "__init__.py").read_text())) or ""
    assert doc and "later issues" not in doc, f"{package}/__init__.py needs a docstring that says what it holds"
