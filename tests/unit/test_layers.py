"""The layering docs/architecture.md draws, checked on the source: imports point down only.

Imports inside functions count too: a lazy import of another project module is a dependency all the same
(third-party SDKs loaded lazily by a backend's factory are not project modules, so they are not in the graph)."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("throwctl", "drivers", "calibration")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(tree):
    """Every import statement, in functions too (a lazy import inside the project is still a dependency),
    except under `if TYPE_CHECKING:` (annotations only)."""
    stack = list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.dump(node.test):
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def _graph() -> dict[str, set[str]]:
    modules = {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        out = set()
        for node in _imports(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[:len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                # `from pkg import mod` depends on the module; `from pkg import name`, on the package
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            else:
                continue
            # a package's own __init__ runs before any module in it: not a dependency of one of its modules
            out |= {t for t in targets if t in modules and t != name and not name.startswith(t + ".")}
        graph[name] = out
    return graph


GRAPH = _graph()
# the emulator run as a program reads a rig file (the cell it emulates): an application's entry point that sits
# in the driver package, imported by nothing
ALLOWED = {("drivers.ur5e.emulator.__main__", "throwctl.rig"), ("drivers.delta.emulator.__main__", "throwctl.rig")}


def test_no_import_cycles():
    seen, stack, cycles = set(), [], []

    def visit(m):
        if m in stack:
            cycles.append(stack[stack.index(m):] + [m])
            return
        if m in seen:
            return
        seen.add(m)
        stack.append(m)
        for n in sorted(GRAPH[m]):
            visit(n)
        stack.pop()
    for m in sorted(GRAPH):
        visit(m)
    assert not cycles, "\n".join(" → ".join(c) for c in cycles)


@pytest.mark.parametrize("lower, upper", [
    ("drivers", "throwctl"), ("drivers", "calibration"),             # the drivers know nothing of throwctl
    ("throwctl.plan", "throwctl.session"), ("throwctl.plan", "throwctl.execute"), ("throwctl.plan", "throwctl.record"),
    ("throwctl.plan", "throwctl.control"), ("throwctl.perception", "throwctl.session"),
    ("throwctl.perception", "throwctl.execute"), ("throwctl.control", "throwctl.session"),
    ("throwctl.control", "throwctl.execute"), ("throwctl.execute", "throwctl.session"),
    ("throwctl.record", "throwctl.session"), ("throwctl.view", "throwctl.session"),
    ("throwctl.scale", "throwctl.session"), ("throwctl.execute", "throwctl.scale"),
    ("throwctl.control", "throwctl.scale"), ("throwctl.plan", "throwctl.scale"),
    ("throwctl.plan", "throwctl.learn"), ("throwctl.execute", "throwctl.learn"), ("throwctl.session", "throwctl.learn"),
    ("throwctl.control", "throwctl.learn"), ("throwctl.record", "throwctl.learn"),
])
def test_imports_point_down(lower, upper):
    wrong = sorted(f"{m} imports {n}" for m, deps in GRAPH.items() if m == lower or m.startswith(lower + ".")
                   for n in deps if (n == upper or n.startswith(upper + ".")) and (m, n) not in ALLOWED)
    assert not wrong, wrong


def test_the_verbs_are_imported_by_the_command_line_only():
    """throwctl.app's modules compose the layers below them; only the CLI (and the app itself) imports them, and
    nothing imports the CLI."""
    face = {"throwctl.cli", "throwctl.__main__"}
    wrong = sorted(f"{m} imports {n}" for m, deps in GRAPH.items() for n in deps
                   if (n.startswith("throwctl.app") and not (m in face or m.startswith("throwctl.app")))
                   or (n == "throwctl.cli" and m not in face))
    assert not wrong, wrong
