"""The structure the README promises: imports run one way, no import cycle (function-level imports
included), small files and functions. The layer contracts themselves are import-linter's (``lint-imports``
in CI, ``[tool.importlinter]`` in pyproject.toml); this test also sees what a linter of module-level
imports would miss."""

from __future__ import annotations

import ast
from pathlib import Path

SOURCE = Path(__file__).resolve().parents[1] / "src" / "vigor"
MAX_FILE_LINES = 500
MAX_FUNCTION_LINES = 80
#: Function-level imports of project modules that are allowed, each deferring heavy dependencies:
#: vigor.envs needs the `baselines` extra (gymnasium, Stable-Baselines3, imitation), which the state-action
#: methods use and nothing else of the core may import; a sweep trains its runs through vigor.runner (the
#: methods and tasks: torch, matplotlib, MuJoCo) only when it runs one, so `vigor sweep status` and
#: `--dry-run` read a spec and the run directories without them; vigor.settings resolves configs without
#: the tasks' packages, importing one only for a task from elsewhere (registered or an entry point); the
#: registry
#: vigor.methods.METHODS imports a method's module when the method is first looked up (EM+D-REX's imports
#: scikit-learn, which no other method needs), and vigor.tasks.TASKS a task's package (the Box Pusher's
#: imports MuJoCo and scipy). Issue 22.
DEFERRED_IMPORTS: frozenset[tuple[str, str]] = frozenset(
    {
        ("vigor.methods.state_action", "vigor.envs"),
        ("vigor.settings", "vigor.tasks"),
        ("vigor.experiments.sweep", "vigor.runner"),
        *(
            ("vigor.methods", f"vigor.methods.{m}")
            for m in ("vigor", "drex", "bc_trajectory", "bc_state", "gail")
        ),
        *(("vigor.tasks", f"vigor.tasks.{t}") for t in ("planar_reacher", "panda_reacher", "box_pusher")),
    }
)
#: Modules whose functions may import any project module: each command of the CLI imports what it runs, so
#: that `vigor --help` and the commands that only read (`vigor sweep status`) start without torch and the
#: rest (tests/test_cli_startup.py). Nothing imports the CLI, so its deferred imports can hide no cycle. The
#: program's entry (vigor.__main__) installs its SIGINT handler before it imports the CLI (vigor.interrupts),
#: and so does a sweep's worker process (vigor.experiments.worker) before it imports the library.
DEFERRING_MODULES: frozenset[str] = frozenset({"vigor.cli", "vigor.__main__", "vigor.experiments.worker"})


def _module_name(path: Path) -> str:
    parts = path.relative_to(SOURCE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(path: Path) -> list[tuple[str, ast.AST, bool]]:
    """``(imported vigor module, node, inside a function)`` for every executed import of ``path``."""
    module = _module_name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: list[tuple[str, ast.AST, bool]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                continue  # never executed: annotations only
            inside = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                found.extend((a.name, child, inside) for a in child.names if a.name.startswith("vigor"))
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    base = ".".join(package.split(".")[: len(package.split(".")) - child.level + 1] + [base])
                if base.startswith("vigor"):
                    found.append((base.rstrip("."), child, inside))
            visit(child, inside)

    visit(ast.parse(path.read_text()), False)
    return found


def _resolve(name: str, modules: set[str]) -> str:
    """The project module an import names (``from vigor.tasks import TASKS`` -> ``vigor.tasks``)."""
    while name not in modules and "." in name:
        name = name.rpartition(".")[0]
    return name


def test_no_import_cycle_and_no_function_level_project_imports():
    files = sorted(SOURCE.rglob("*.py"))
    modules = {_module_name(f) for f in files}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    local = []
    for file in files:
        source = _module_name(file)
        for name, node, in_function in _imports(file):
            target = _resolve(name, modules)
            if target != source:
                graph[source].add(target)
            if in_function and (source, target) not in DEFERRED_IMPORTS and source not in DEFERRING_MODULES:
                local.append(f"{file.relative_to(SOURCE)}:{node.lineno} imports {name}")
    assert not local, "function-level imports of project modules:\n" + "\n".join(local)

    state: dict[str, int] = {}  # 1: on the DFS stack, 2: done
    stack: list[str] = []

    def visit(module: str) -> list[str] | None:
        state[module] = 1
        stack.append(module)
        for target in sorted(graph[module]):
            if state.get(target) == 1:
                return stack[stack.index(target) :] + [target]
            if target not in state and (cycle := visit(target)):
                return cycle
        stack.pop()
        state[module] = 2
        return None

    for module in sorted(graph):
        if module not in state:
            cycle = visit(module)
            assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_layers_hold_for_every_import():
    """Tasks never import demos, methods, the runner or the CLI; policy and discriminator never import
    tasks; nothing imports the CLI (the core of the import-linter contract, function-level imports too)."""
    forbidden = {
        "vigor.tasks": ("vigor.demos", "vigor.methods", "vigor.runner", "vigor.cli", "vigor.evaluation"),
        "vigor.policy": ("vigor.tasks", "vigor.demos", "vigor.methods", "vigor.cli"),
        "vigor.discriminator": ("vigor.tasks", "vigor.demos", "vigor.methods", "vigor.cli"),
        "vigor": ("vigor.cli",),
    }
    broken = []
    for file in sorted(SOURCE.rglob("*.py")):
        source = _module_name(file)
        if source in ("vigor.cli", "vigor.__main__"):  # the program's entry imports the CLI
            continue
        for layer, banned in forbidden.items():
            if source == layer or source.startswith(layer + "."):
                for name, node, _ in _imports(file):
                    if any(name == b or name.startswith(b + ".") for b in banned):
                        broken.append(f"{file.relative_to(SOURCE)}:{node.lineno} imports {name}")
    assert not broken, "\n".join(broken)


def test_files_and_functions_stay_small():
    too_long = []
    for file in sorted(SOURCE.rglob("*.py")):
        text = file.read_text()
        if len(text.splitlines()) > MAX_FILE_LINES:
            too_long.append(f"{file.relative_to(SOURCE)}: {len(text.splitlines())} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    too_long.append(f"{file.relative_to(SOURCE)}:{node.lineno} {node.name}: {length} lines")
    assert not too_long, "\n".join(too_long)
