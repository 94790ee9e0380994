"""The architecture the folder tree shows: each layer imports only layers below it, there is
no import circle between modules, and the ROS-free layers stay free of rclpy.

    rank 0  neural_block_control.core, sim_plant    the math (each imports only itself)
    rank 1  neural_block_control.loop               the loop's rules, ROS-free
    rank 2  neural_block_control.params            schema, files, experiment, factory
    rank 3  neural_block_control.bag               bags, ROS-free
    rank 4  neural_block_control.nodes             rclpy adapters
    rank 5  neural_block_control.app               command line, runner, in-process loop

Every import counts, also one inside a function: a lazy import is still a dependency.

Three conventions are checked here as well, as they are read from the code the same way: no
log call of the nodes passes rclpy's throttle_duration_sec (LoopNode.log_due instead), the one
test module the unit layer does not collect has only slow tests, and every ROS test that runs
a realtime loop is marked `timing` (`make test` runs the others two at a time).
"""
from __future__ import annotations

import ast
import functools
import subprocess
import sys
from pathlib import Path
from typing import Iterator

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("neural_block_control", "sim_plant")
RANK = {"neural_block_control.core": 0, "sim_plant": 0, "neural_block_control.loop": 1,
        "neural_block_control.params": 2, "neural_block_control.bag": 3,
        "neural_block_control.nodes": 4, "neural_block_control.app": 5}
#: the two math layers import nothing of each other either
LEAVES = ("neural_block_control.core", "sim_plant")
#: what may import nothing of ROS (rclpy, message packages)
ROS_FREE = ("neural_block_control.core", "sim_plant", "neural_block_control.loop",
            "neural_block_control.params", "neural_block_control.bag")
ROS_MODULES = ("rclpy", "sensor_msgs", "std_msgs", "trajectory_msgs", "rosgraph_msgs",
               "builtin_interfaces", "rcl_interfaces", "std_srvs", "diagnostic_msgs")


@functools.cache
def modules() -> dict[str, Path]:
    """Every module of the two packages, by dotted name (read once per session)."""
    out = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


@functools.cache
def tree(path: Path) -> ast.Module:
    """A module's syntax tree (parsed once per session, for every rule below)."""
    return ast.parse(path.read_text(), str(path))


def _marks(decorators: list[ast.expr]) -> set[str]:
    """The names of the pytest marks among decorators (or a pytestmark value's elements)."""
    out = set()
    for d in decorators:
        text = ast.unparse(d.func if isinstance(d, ast.Call) else d)
        if text.startswith("pytest.mark."):
            out.add(text.split(".")[2])
    return out


def _statements(body: list[ast.stmt]) -> Iterator[ast.stmt]:
    """Every statement of a block and of the blocks inside it (functions, classes, if, try,
    with, loops, match). An import is a statement, so expressions, most of a tree's nodes,
    need not be visited."""
    for statement in body:
        yield statement
        for field in ("body", "orelse", "finalbody"):
            yield from _statements(getattr(statement, field, None) or [])
        for block in (getattr(statement, "handlers", None) or []) + (getattr(statement, "cases", None) or []):
            yield from _statements(block.body)


@functools.cache
def imports(name: str, path: Path) -> frozenset[str]:
    """Absolute names of everything `name` imports (relative imports resolved; parsed once)."""
    found: set[str] = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in _statements(tree(path).body):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[:len(package.split(".")) - node.level + 1] + ([base] if base else []))
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    return frozenset(found)


def layer(name: str) -> str | None:
    """The layer a module belongs to (None: the top-level package files)."""
    for prefix in sorted(RANK, key=len, reverse=True):
        if name == prefix or name.startswith(prefix + "."):
            return prefix
    return None


def project_edges() -> dict[str, set[str]]:
    """module -> the project modules it imports."""
    mods = modules()
    edges = {}
    for name, path in mods.items():
        edges[name] = {m for m in imports(name, path) if m in mods and m != name}
    return edges


def test_every_module_belongs_to_a_layer() -> None:
    loose = [m for m in modules() if layer(m) is None and m not in ("neural_block_control",
                                                                    "neural_block_control.__main__")]
    assert not loose, f"modules outside the layers: {loose}"


def test_layers_import_only_downwards() -> None:
    wrong = []
    for name, targets in project_edges().items():
        source = layer(name)
        if source is None:
            continue
        for target in targets:
            into = layer(target)
            if into is None or into == source:
                continue
            if RANK[into] >= RANK[source] or (source in LEAVES and into in LEAVES):
                wrong.append(f"{name} -> {target}")
    assert not wrong, "imports against the layering:\n" + "\n".join(sorted(wrong))


def test_no_import_circle() -> None:
    """Tarjan's strongly connected components of the module graph: each must be one module."""
    edges = project_edges()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []
    sys.setrecursionlimit(10000)

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in edges:
        if v not in index:
            visit(v)
    assert not circles, f"import circles: {circles}"


def test_no_node_logs_through_rclpys_throttle() -> None:
    """rclpy's throttle_duration_sec finds its call site from the caller's frame and source on
    every call, suppressed or not (0.47 ms a call on this machine): on a fault that repeats
    every sample that was more than a controller's whole sample. The nodes throttle with
    LoopNode.log_due, which decides before anything is formatted."""
    found = []
    for name, path in modules().items():
        if "throttle_duration_sec" not in path.read_text():
            continue        # the keyword is not named there, so no call passes it
        for node in ast.walk(tree(path)):
            if isinstance(node, ast.Call) and any(k.arg == "throttle_duration_sec" for k in node.keywords):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not found, found


def test_the_module_the_unit_layer_does_not_collect_has_only_slow_tests() -> None:
    """`make test-fast` does not collect test_codec_fuzz.py (hypothesis costs 0.25 s a process
    to import): a test there that is not marked slow would be left out of the unit layer."""
    path = Path(__file__).with_name("test_codec_fuzz.py")
    tests = [node for node in tree(path).body if isinstance(node, ast.FunctionDef) and node.name.startswith("test")]
    unmarked = [t.name for t in tests if "slow" not in _marks(t.decorator_list)]
    assert len(tests) >= 2 and not unmarked, ([t.name for t in tests], unmarked)
    assert "--ignore=test/test_codec_fuzz.py" in (ROOT / "Makefile").read_text()


def test_ros_free_layers_name_no_ros_package() -> None:
    wrong = []
    for name, path in modules().items():
        if layer(name) in ROS_FREE:
            for imported in imports(name, path):
                if imported.split(".")[0] in ROS_MODULES:
                    wrong.append(f"{name} imports {imported}")
    assert not wrong, "\n".join(wrong)


@functools.cache
def fresh_interpreter() -> subprocess.CompletedProcess[str]:
    """One fresh interpreter for both import checks below (a start costs about a second):
    first every ROS-free module, then the ROS modules loaded by then are printed, then every
    tool is imported."""
    names = [m for m in modules() if layer(m) in ROS_FREE]
    tools = sorted(str(p) for p in (ROOT / "tools").glob("*.py"))
    code = ("import importlib.util, sys\n" + "".join(f"import {m}\n" for m in names)
            + "print(sorted(m for m in sys.modules if m.split('.')[0] in %r), flush=True)\n" % (ROS_MODULES,)
            + "for path in %r:\n"
              "    spec = importlib.util.spec_from_file_location('tool', path)\n"
              "    spec.loader.exec_module(importlib.util.module_from_spec(spec))\n"
              "print('tools imported')\n" % (tools,))
    assert tools
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)


@pytest.mark.slow   # a fresh interpreter
def test_importing_the_ros_free_layers_loads_no_rclpy() -> None:
    """Also through third-party imports: a fresh interpreter imports every ROS-free module."""
    lines = fresh_interpreter().stdout.splitlines()
    assert lines, fresh_interpreter().stderr
    assert lines[0] == "[]", lines[0]


@pytest.mark.slow   # a fresh interpreter
def test_every_tool_still_imports() -> None:
    """tools/ (benchmarks, the soak) is not imported by the package or the tests otherwise: a
    module they use that moved must fail here, not when someone runs `make soak`."""
    result = fresh_interpreter()
    assert result.returncode == 0 and result.stdout.splitlines()[-1:] == ["tools imported"], result.stderr


def test_every_ros_test_of_a_realtime_loop_is_marked_timing() -> None:
    """A ROS test that runs anything in realtime (the word in the test or its decorators:
    `--mode realtime`, `mode:=realtime`, `realtime=True`) runs one at a time: beside another
    test its SCHED_FIFO loop would take that test's core, and that test's load would make this
    one's watchdog latch. (A fixture that runs a realtime loop is not seen here.)"""
    unmarked = []
    for path in sorted(Path(__file__).parent.glob("test_*.py")):
        text = path.read_text()
        if "mark.ros" not in text or "realtime" not in text:
            continue
        lines = text.splitlines()
        module = tree(path)
        module_marks: set[str] = set()
        for node in module.body:
            if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "pytestmark" for t in node.targets):
                value = node.value
                module_marks |= _marks(list(value.elts) if isinstance(value, (ast.List, ast.Tuple)) else [value])
        for node in module.body:
            if not (isinstance(node, ast.FunctionDef) and node.name.startswith("test_")):
                continue
            marks = module_marks | _marks(node.decorator_list)
            if "ros" not in marks or "timing" in marks:
                continue
            first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
            if any("realtime" in line for line in lines[first - 1:node.end_lineno]):
                unmarked.append(f"{path.name}::{node.name}")
    assert not unmarked, unmarked


#: what waits on, or measures, the wall clock in a test (a process's CPU clock is no wall clock)
WALL_CLOCK_CALLS = ("time.sleep(", "time.monotonic(")


def test_every_test_without_ros_on_the_wall_clock_is_marked_wallclock() -> None:
    """A test without ROS whose code waits on or measures the wall clock (its own, or that of a
    fixture or helper of its module it names) is marked `wallclock`: the others run in the idle
    scheduling class beside the timing phase (tools/run_tests.sh), where a process can wait a
    second or more for a core and a watchdog or deadline would trip on that, not on the code."""
    unmarked = []
    for path in sorted(Path(__file__).parent.glob("test_*.py")):
        text = path.read_text()
        if "mark.ros" in text or not any(call in text for call in WALL_CLOCK_CALLS):
            continue
        module = tree(path)
        helpers = {node.name: ast.unparse(node) for node in module.body if isinstance(node, ast.FunctionDef)}
        for node in module.body:
            if not (isinstance(node, ast.FunctionDef) and node.name.startswith("test_")):
                continue
            named = {n.id for n in ast.walk(node) if isinstance(n, ast.Name)} | {a.arg for a in node.args.args}
            code = ast.unparse(node) + "".join(helpers[name] for name in named if name in helpers)
            if any(call in code for call in WALL_CLOCK_CALLS) and "wallclock" not in _marks(node.decorator_list):
                unmarked.append(f"{path.name}::{node.name}")
    assert not unmarked, unmarked
