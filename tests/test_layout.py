"""The package's shape, read from its source with ``ast`` (nothing is imported):

* no private name crosses a module: no ``from X import _name``, no ``X._name`` and no
  ``setattr(X, "_name", ...)`` of a name the using module does not define itself
  (``self._x`` / ``cls._x`` aside: a class's own members), in lsindy_torch, tests or
  scripts;
* no import cycle among lsindy_torch's modules, counting every import: at module level,
  inside functions and under ``TYPE_CHECKING`` alike (an import moved into a function to
  break a cycle is still the cycle);
* Hydra is imported by the console scripts (``lsindy_torch/cli``) only;
* the layers import downwards only (data, regression, identification, dynamics below runs,
  diagnosis and cli).
"""
from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "lsindy_torch"

# public names that start with an underscore: namedtuple's API, and os._exit (the
# documented exit without the interpreter's cleanup: cli/__init__.py ends a single run so)
PUBLIC_UNDERSCORE = {"_replace", "_asdict", "_fields", "_make", "_field_defaults", "_exit"}
# other libraries' private members that are used knowingly, with where and why
THIRD_PARTY_PRIVATE = {
    "_version": "torch.Tensor's in-place version counter: optim/base.py notices a weight "
                "changed in place",
    "_get_file_writer": "torch.utils.tensorboard.SummaryWriter's event file, flushed by "
                        "runs/tensorboard_logger.py",
    "_make_submission_file_text": "submitit's job script, read by tests/test_launchers.py",
    "_estimate_error": "scipy's RungeKutta step hook, batched by data/simulate.py",
    "_optimizer_step_pre_hooks": "torch.optim.Optimizer's hooks: optim/solve.py calls them",
    "_optimizer_step_post_hooks": "(the same)",
    "_global_optimizer_pre_hooks": "(the same, torch.optim.optimizer's global ones)",
    "_global_optimizer_post_hooks": "(the same)",
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted((ROOT / PACKAGE).rglob("*.py"))}


def source_files() -> list[Path]:
    files = [*(ROOT / PACKAGE).rglob("*.py"), *(ROOT / "tests").rglob("*.py"),
             *(ROOT / "scripts").rglob("*.py")]
    return sorted(p for p in files if ".venv" not in p.parts)


def parse(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def is_private(name: str) -> bool:
    """``_x`` (not ``__x__``, nor Hydra's ``_target_``-style keys, nor the names above)."""
    return (name.startswith("_") and not name.startswith("__") and not name.endswith("_")
            and name not in PUBLIC_UNDERSCORE and name not in THIRD_PARTY_PRIVATE)


def imported_from(path: Path, node: ast.ImportFrom) -> str:
    """The absolute module name of a ``from ... import`` (relative ones resolved)."""
    if not node.level:
        return node.module or ""
    here = module_name(path).split(".")
    if path.name != "__init__.py":
        here = here[:-1]  # a module's package
    base = here[:len(here) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def defined_names(tree: ast.Module) -> set[str]:
    """Every name a module binds itself: functions, classes, assignments (to names and to
    attributes such as ``self._x``), parameters and import aliases."""
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            names.add(node.attr)
        elif isinstance(node, ast.arg):
            names.add(node.arg)
        elif isinstance(node, ast.alias):
            names.add(node.asname or node.name.split(".")[0])
    return names


def private_uses(path: Path) -> list[str]:
    tree = parse(path)
    own = defined_names(tree)
    where = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            out += [f"{where}:{node.lineno}: from {imported_from(path, node)} import "
                    f"{a.name}" for a in node.names if is_private(a.name)]
        elif isinstance(node, ast.Attribute) and is_private(node.attr) \
                and node.attr not in own:
            receiver = node.value
            if isinstance(receiver, ast.Name) and receiver.id in ("self", "cls"):
                continue
            out.append(f"{where}:{node.lineno}: {ast.unparse(node)}")
        elif isinstance(node, ast.Call) and len(node.args) >= 2 \
                and (getattr(node.func, "id", None) or getattr(node.func, "attr", None)) in (
                    "setattr", "getattr", "delattr", "hasattr") \
                and isinstance(node.args[1], ast.Constant) and isinstance(node.args[1].value, str) \
                and is_private(node.args[1].value) and node.args[1].value not in own:
            # monkeypatch.setattr(module, "_name", ...) and the like
            out.append(f"{where}:{node.lineno}: {ast.unparse(node)}")
    return out


def test_private_use_finder(tmp_path):
    path = tmp_path / "user.py"
    path.write_text("from lsindy_torch.identification import selection\n"
                    "from lsindy_torch.identification.fit import _hidden\n"
                    "class A:\n"
                    "    def f(self, monkeypatch):\n"
                    "        self._mine = selection._helper(self._other)\n"
                    "        monkeypatch.setattr(selection, '_flag', 1)\n"
                    "        return self._mine._mine, _hidden\n")
    found = {f.split(": ", 1)[1] for f in private_uses(path)}
    # self._other is a class's own member; self._mine._mine is defined here
    assert found == {"from lsindy_torch.identification.fit import _hidden",
                     "selection._helper", "monkeypatch.setattr(selection, '_flag', 1)"}


def test_no_private_name_crosses_a_module():
    bad = [use for path in source_files() for use in private_uses(path)]
    assert not bad, "private names used outside their module:\n" + "\n".join(bad)


@functools.lru_cache(maxsize=None)
def import_graph() -> dict[str, set[str]]:
    """{module: the lsindy_torch modules it imports}, every import statement counted. A
    module imported from another package also runs that package's ``__init__`` (and its
    parents', the root's aside), which counts as an import of it."""
    modules = package_modules()
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        targets: set[str] = set()
        for node in ast.walk(parse(path)):
            if isinstance(node, ast.Import):
                targets |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = imported_from(path, node)
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    targets.add(sub if sub in modules else base)
        own_packages = {".".join(name.split(".")[:k]) for k in range(1, name.count(".") + 1)}
        if path.name == "__init__.py":
            own_packages.add(name)
        edges = set()
        for t in targets:
            while t and t not in modules:  # `import a.b.c` of a name inside a module
                t = t.rpartition(".")[0]
            if not t.startswith(PACKAGE) or t == name:
                continue
            edges.add(t)
            parts = t.split(".")
            for k in range(2, len(parts)):
                parent = ".".join(parts[:k])
                if parent in modules and parent not in own_packages:
                    edges.add(parent)
        graph[name] = edges
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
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
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    found = cycles(import_graph())
    assert not found, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in found)


def test_cycle_finder_sees_a_function_level_cycle(tmp_path):
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_hydra_only_in_the_console_scripts():
    bad = []
    for name, path in package_modules().items():
        if name == f"{PACKAGE}.cli" or name.startswith(f"{PACKAGE}.cli."):
            continue
        for node in ast.walk(parse(path)):
            mods = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                    [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level
                    else [])
            bad += [f"{name}:{node.lineno}: {m}" for m in mods
                    if m == "hydra" or m.startswith("hydra.")]
    assert not bad, "hydra imported outside lsindy_torch/cli:\n" + "\n".join(bad)


# Each layer may import the layers before it in this list (and itself), never later ones.
LAYERS = ["errors", "version", "lean_torch", "library", "optim", "systems", "data", "differentiation",
          "regression", "dynamics", "identification", "runs", "diagnosis", "cli"]


def layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


@pytest.mark.parametrize("module", sorted(package_modules()))
def test_layers_import_downwards(module):
    graph = import_graph()
    if not layer(module):
        return  # the package's own __init__: the public face, above every layer
    assert layer(module) in LAYERS, f"{module} is in no layer of {LAYERS}"
    rank = LAYERS.index(layer(module))
    upward = [t for t in graph[module] if layer(t) and LAYERS.index(layer(t)) > rank]
    assert not upward, f"{module} imports a later layer: {sorted(upward)}"
