"""The package's import structure: no import cycles, pure modules free of ROS, a loud CLI.

The import graph is read from the source (AST), not from ``sys.modules``: every ``import`` and
``from ... import`` counts wherever it is (module level or inside a function), and
``from fso_ros import x`` counts as importing ``fso_ros.x`` when ``x`` is a module. Only the
imports under ``if TYPE_CHECKING:`` are left out (they never run).
"""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

PACKAGE_DIR = Path(__file__).resolve().parent.parent / "fso_ros"
#: Top-level names of the ROS Python packages (rclpy and the message packages the nodes use).
ROS_ROOTS = frozenset({"rclpy", "std_msgs", "rcl_interfaces", "builtin_interfaces", "rosidl_runtime_py",
                       "rosbag2_py", "rmw", "rpyutils"})
#: Modules that must never import ROS, directly or through another fso_ros module (prefixes end in '.').
PURE = ("fso_ros.models.", "fso_ros.models", "fso_ros.synthesis", "fso_ros.certificate", "fso_ros.metrics",
        "fso_ros.simulation", "fso_ros.config", "fso_ros.design", "fso_ros.control_law", "fso_ros.delay_design", "fso_ros.degradation",
        "fso_ros.link_budget", "fso_ros.link_cli", "fso_ros.validation", "fso_ros.noise", "fso_ros.errors",
        "fso_ros.paramfile", "fso_ros.cdr", "fso_ros.plots", "fso_ros.analysis", "fso_ros.topology",
        "fso_ros.cliutil", "fso_ros.bag", "fso_ros.bag.", "fso_ros.nodes.node_parameters", "fso_ros.ros",
        "fso_ros.ros.signals", "fso_ros.ros.realtime", "fso_ros.ros.domain", "fso_ros.ros.clock", "fso_ros.ros.report",
        "fso_ros.ros.sync", "fso_ros.ros.args")
#: ... except these (``fso replay`` starts the rclpy node once its arguments are checked).
NOT_PURE = ("fso_ros.bag.cli",)


def module_files(package_dir: Path = PACKAGE_DIR) -> dict[str, Path]:
    """Dotted module name -> source file, for every module of the package."""
    out = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = list(path.relative_to(package_dir.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    found: list[ast.Import | ast.ImportFrom] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            found.append(node)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def import_graph(package_dir: Path = PACKAGE_DIR) -> dict[str, set[str]]:
    """Module -> the fso_ros modules it imports, plus the ROS roots (e.g. ``'rclpy'``) it imports."""
    files = module_files(package_dir)

    def owner(dotted: str) -> str | None:  # the module a dotted name lives in (a.b.func -> a.b)
        parts = dotted.split(".")
        for n in range(len(parts), 0, -1):
            if ".".join(parts[:n]) in files:
                return ".".join(parts[:n])
        return None

    graph: dict[str, set[str]] = {}
    for module, path in files.items():
        is_package = path.name == "__init__.py"
        deps: set[str] = set()
        for node in _imports(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                if node.level:
                    base = module.split(".") if is_package else module.split(".")[:-1]
                    base = base[:len(base) - (node.level - 1)]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                submodules = [f"{source}.{a.name}" for a in node.names if f"{source}.{a.name}" in files]
                # from pkg import module: the module; from pkg import name: pkg itself
                targets = submodules if len(submodules) == len(node.names) else [source, *submodules]
            for target in targets:
                root = target.split(".")[0]
                if root in ROS_ROOTS:
                    deps.add(root)
                elif root == "fso_ros":
                    dep = owner(target)
                    if dep is not None and dep != module:
                        deps.add(dep)
        graph[module] = deps
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One import cycle (a closed path ``a -> b -> ... -> a``) per strongly connected component."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []

    def connect(v: str) -> None:  # Tarjan; the package is small enough for recursion
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in graph:
                continue
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1 or v in graph.get(v, ()):
                components.append(component)

    for v in sorted(graph):
        if v not in index:
            connect(v)
    out = []
    for component in components:  # a shortest path back to the start, inside the component
        start = min(component)
        paths = {start: [start]}
        frontier = [start]
        cycle: list[str] | None = None
        while frontier and cycle is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v] & component):
                    if w == start:
                        cycle = paths[v] + [start]
                        break
                    if w not in paths:
                        paths[w] = paths[v] + [w]
                        nxt.append(w)
                if cycle is not None:
                    break
            frontier = nxt
        out.append(cycle or sorted(component))
    return out


def ros_path(graph: dict[str, set[str]], module: str) -> list[str] | None:
    """A chain of imports from ``module`` to a ROS package, or None."""
    paths = {module: [module]}
    frontier = [module]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph.get(v, ())):
                if w in ROS_ROOTS:
                    return paths[v] + [w]
                if w not in paths:
                    paths[w] = paths[v] + [w]
                    nxt.append(w)
        frontier = nxt
    return None


def _is_pure(module: str) -> bool:
    if module in NOT_PURE:
        return False
    return any(module == p or (p.endswith(".") and module.startswith(p)) for p in PURE)


# ----- the graph reader itself ----------------------------------------------------------------
def test_graph_reader_sees_function_imports_module_tables_and_cycles(tmp_path: Path) -> None:
    pkg = tmp_path / "fso_ros"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("from fso_ros.sub.b import thing\n")
    (pkg / "a.py").write_text("def f():\n    from fso_ros.sub import b\n    return b\n")
    (pkg / "sub" / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import fso_ros.c\n"
                                      "thing = 1\ndef g():\n    from .. import c\n")
    (pkg / "c.py").write_text("import fso_ros.a\nimport rclpy.node\n")
    (pkg / "d.py").write_text("from fso_ros.sub import thing\n")
    graph = import_graph(pkg)
    assert graph["fso_ros.a"] == {"fso_ros.sub.b"}  # in a function, a module imported by name
    assert graph["fso_ros.sub.b"] == {"fso_ros.c"}  # relative; the TYPE_CHECKING import is not counted
    assert graph["fso_ros.c"] == {"fso_ros.a", "rclpy"}
    assert graph["fso_ros.d"] == {"fso_ros.sub"}  # a name, not a module: the package
    assert cycles(graph) == [["fso_ros.a", "fso_ros.sub.b", "fso_ros.c", "fso_ros.a"]]
    assert ros_path(graph, "fso_ros.d") == ["fso_ros.d", "fso_ros.sub", "fso_ros.sub.b", "fso_ros.c", "rclpy"]
    assert ros_path(graph, "fso_ros.sub") is not None and ros_path({"x": {"y"}, "y": set()}, "x") is None


# ----- the package ---------------------------------------------------------------------------
def test_no_import_cycles() -> None:
    found = cycles(import_graph())
    assert not found, "import cycles: " + "; ".join(" -> ".join(c) for c in found)


def test_pure_modules_never_import_ros() -> None:
    graph = import_graph()
    pure = [m for m in graph if _is_pure(m)]
    assert len(pure) >= 25, sorted(pure)  # the list names modules that exist
    for name in ("fso_ros.synthesis", "fso_ros.metrics", "fso_ros.simulation", "fso_ros.config", "fso_ros.design",
                 "fso_ros.models.plant", "fso_ros.analysis", "fso_ros.topology"):
        assert name in pure, name
    offending = {m: ros_path(graph, m) for m in pure if ros_path(graph, m) is not None}
    assert not offending, "pure modules that import ROS: " + "; ".join(
        " -> ".join(path or []) for path in offending.values())
    # and the check sees ROS where it is
    assert ros_path(graph, "fso_ros.nodes.hinf_controller") is not None
    for name in ("qos", "spin", "subscriptions", "node", "loops", "run", "help"):
        assert ros_path(graph, f"fso_ros.ros.{name}") is not None, name
    assert ros_path(graph, "fso_ros.bag.cli") is not None


def test_ros_package_is_one_concern_per_module_and_the_old_grab_bags_are_gone() -> None:
    graph = import_graph()
    ros = sorted(m for m in graph if m.startswith("fso_ros.ros."))
    assert ros == sorted(f"fso_ros.ros.{name}" for name in (
        "args", "clock", "domain", "help", "loops", "node", "qos", "realtime", "report", "run", "signals", "spin",
        "subscriptions", "sync")), ros
    assert "fso_ros.rosutil" not in graph and "fso_ros.nodes.common" not in graph
    # the node files build on the package, never on one another
    for module, deps in graph.items():
        if module.startswith("fso_ros.nodes.") and module != "fso_ros.nodes.node_parameters":
            assert not {d for d in deps if d.startswith("fso_ros.nodes.")} - {"fso_ros.nodes.node_parameters"}, module


def _private_self_names(tree: ast.AST) -> set[str]:
    """``_name`` of every ``self._name`` a module uses, and of every ``def _name`` it defines."""
    out = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name)
           and n.value.id == "self" and n.attr.startswith("_") and not n.attr.startswith("__")}
    out |= {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name.startswith("_")
            and not n.name.startswith("__")}
    return out


def test_nodes_use_no_private_state_of_the_base_class() -> None:
    # issue 13: a node (the recorder among them) works through FsoNode's public methods and attributes
    base = _private_self_names(ast.parse((PACKAGE_DIR / "ros" / "node.py").read_text(encoding="utf-8")))
    assert {"_last_valid", "_polled", "_pending"} <= base  # the check sees the base class's private state
    for path in sorted((PACKAGE_DIR / "nodes").glob("*.py")):
        used = _private_self_names(ast.parse(path.read_text(encoding="utf-8")))
        assert not used & base, f"{path.name} uses private state of FsoNode: {sorted(used & base)}"


@pytest.mark.parametrize("name", ["fso_ros.ros.clock", "fso_ros.ros.args", "fso_ros.ros.domain", "fso_ros.ros.sync",
                                  "fso_ros.ros.realtime", "fso_ros.ros.signals", "fso_ros.ros.report"])
def test_pure_ros_modules_import_without_rclpy(name: str) -> None:
    code = f"import sys, importlib; importlib.import_module({name!r}); print('rclpy' in sys.modules)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"


def test_command_modules_do_not_import_the_parser() -> None:
    graph = import_graph()
    importers = sorted(m for m, deps in graph.items() if "fso_ros.cli" in deps)
    assert importers == [], importers


def test_parser_registers_every_command() -> None:
    from fso_ros.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert sorted(sub.choices) == sorted(["design", "simulate", "params", "launch", "analyze", "bag", "replay",
                                          "reproduce", "bench", "link", "sweep"])


def test_a_command_module_that_fails_to_import_fails_the_cli_loudly() -> None:
    # An internal import error (a typo in a command module) must surface as the error it is,
    # not as an 'invalid choice' for that command.
    code = textwrap.dedent("""
        import sys
        class Broken:
            def find_spec(self, name, path=None, target=None):
                if name == "fso_ros.sweep":
                    raise ImportError("No module named 'fso_ros.sweep_typo'", name="fso_ros.sweep_typo")
                return None
        sys.meta_path.insert(0, Broken())
        from fso_ros.cli import main
        sys.exit(main(["params"]))
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "fso_ros.sweep_typo" in proc.stderr and "ImportError" in proc.stderr


@pytest.mark.parametrize("name", ["fso_ros.cli", "fso_ros.analysis", "fso_ros.bag.cli", "fso_ros.launch"])
def test_command_modules_import_without_ros(name: str) -> None:
    # importing the parser and the command modules does not load rclpy (fso --help, fso analyze stay light)
    code = f"import sys, importlib; importlib.import_module({name!r}); print('rclpy' in sys.modules)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"
