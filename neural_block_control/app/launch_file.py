"""A small interpreter of ROS 2's YAML launch format: the subset launch/*.launch.yaml uses.

There is no `launch`/`launch_ros` from PyPI, yet `nbc run` should start exactly the nodes a
`ros2 launch` of the same file starts, with the same parameter layering, so the node list
lives in one place. Supported (anything else is an error, not silently ignored):

    launch:
    - arg: {name: N, default: D, description: ...}
    - node: {pkg, exec, name, namespace, param: [{from: FILE} | {name: K, value: V}],
             ros_args: "...", if: COND, unless: COND}

Substitutions in any string: $(var N), $(find-pkg-share PKG), $(dirname) (the launch file's
folder), $(eval EXPR) where EXPR is a
Python literal comparison (==, !=, in, not in, and, or, not, of strings and numbers),
nested inside quoted arguments as launch allows: $(eval '"$(var controller)" == "pid"').
Conditions take true/false/1/0 (any case), as launch's IfCondition.

The result is a list of ProcessSpec (argv, extra env, name): like launch_ros, parameters are
passed as `--params-file` in the order given (name/value pairs through a generated file, so
the order holds), the node name and namespace as remaps.
"""
from __future__ import annotations

import ast
import os
import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

#: PyYAML's safe loader, through libyaml where the wheel has it (the same values, and a
#: launch file parses in a tenth of the pure-Python parser's ~50 ms)
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

PACKAGE = "neural_block_control"
#: every node's first parameter file (an empty `/**` section): rclpy applies the node entries of
#: its files in the order they first appear, so without it a `/**` value in a later file would
#: replace a node's own entry from an earlier one, unlike experiment.compose's layering
#: (docs/ros_interface.md, "Parameters")
WILDCARDS_FIRST = "config/wildcards_first.yaml"


class LaunchError(ValueError):
    """The launch file uses something this interpreter does not support, or is wrong."""


@dataclass
class ProcessSpec:
    """One process to start: argv[0] is the resolved executable; `prefix` (the node's
    launch-prefix, e.g. `nice -n 10`) execs it, so the process is still the node's."""

    name: str
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)
    package: str = ""
    executable: str = ""
    param_files: list[str] = field(default_factory=list)
    prefix: list[str] = field(default_factory=list)

    @property
    def command(self) -> list[str]:
        """What to execute: the prefix, then argv."""
        return [*self.prefix, *self.argv]


# ------------------------------------------------------------------------------ lookup
def prefixes() -> list[Path]:
    """Install prefixes as `ros2 run` searches them: AMENT_PREFIX_PATH, then this Python's
    prefix (a venv with an editable install puts console scripts in <venv>/lib/<pkg>/)."""
    out = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for extra in (Path(sys.prefix),):
        if extra not in out:
            out.append(extra)
    return out


def find_executable(package: str, executable: str) -> Path:
    """<prefix>/lib/<package>/<executable> (the ament layout), first prefix that has it."""
    searched = []
    for prefix in prefixes():
        candidate = prefix / "lib" / package / executable
        searched.append(str(candidate))
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return candidate
    raise LaunchError(f"executable {executable!r} of package {package!r} not found; looked for "
                      + ", ".join(searched) + " (install the package: `make setup` or colcon build)")


def find_package_share(package: str) -> Path:
    """<prefix>/share/<package> of the first prefix whose ament index lists the package; for
    this package, otherwise the folder holding config/ (the source tree of an editable
    install)."""
    for prefix in prefixes():
        marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / package
        if marker.is_file():
            return prefix / "share" / package
    if package == PACKAGE:
        from neural_block_control.params.files import package_share

        return package_share()
    raise LaunchError(f"$(find-pkg-share {package}): package not found in the ament index of "
                      + ", ".join(map(str, prefixes())))


# ------------------------------------------------------------------------------ substitutions
def _split_args(text: str, start: int) -> tuple[list[str], int]:
    """Arguments of a substitution from text[start:] up to its closing ')': whitespace
    separated, quoted with ' or " (quotes removed, nested $(...) kept for expansion)."""
    args: list[str] = []
    current: list[str] = []
    i, quote, depth, in_arg = start, "", 0, False
    while i < len(text):
        ch = text[i]
        if quote:
            if ch == quote and depth == 0:
                quote = ""
            elif text.startswith("$(", i):
                depth += 1
                current.append("$(")
                i += 2
                continue
            elif ch == ")" and depth:
                depth -= 1
                current.append(ch)
            else:
                current.append(ch)
            i += 1
            continue
        if text.startswith("$(", i):
            depth += 1
            current.append("$(")
            in_arg = True
            i += 2
            continue
        if ch == ")":
            if depth == 0:
                if in_arg:
                    args.append("".join(current))
                return args, i + 1
            depth -= 1
            current.append(ch)
        elif ch in "'\"" and depth == 0:
            quote, in_arg = ch, True
        elif ch.isspace() and depth == 0:
            if in_arg:
                args.append("".join(current))
                current, in_arg = [], False
        else:
            current.append(ch)
            in_arg = True
        i += 1
    raise LaunchError(f"unterminated substitution in {text!r}")


def substitute(text: str, context: Mapping[str, str]) -> str:
    """Expand $(var), $(find-pkg-share) and $(eval) in `text` (recursively)."""
    out: list[str] = []
    i = 0
    while i < len(text):
        j = text.find("$(", i)
        if j < 0:
            out.append(text[i:])
            break
        out.append(text[i:j])
        k = j + 2
        while k < len(text) and not text[k].isspace() and text[k] != ")":
            k += 1
        kind = text[j + 2:k]
        args, end = _split_args(text, k)
        values = [substitute(a, context) for a in args]
        out.append(_evaluate(kind, values, context, text))
        i = end
    return "".join(out)


def _evaluate(kind: str, args: list[str], context: Mapping[str, str], text: str) -> str:
    if kind == "var":
        if len(args) != 1:
            raise LaunchError(f"$(var ...) takes one name: {text!r}")
        if args[0] not in context:
            raise LaunchError(f"$(var {args[0]}): no launch argument {args[0]!r} "
                              f"(declared: {', '.join(context) or 'none'})")
        return context[args[0]]
    if kind == "find-pkg-share":
        if len(args) != 1:
            raise LaunchError(f"$(find-pkg-share ...) takes one package: {text!r}")
        return str(find_package_share(args[0]))
    if kind == "dirname":
        if args or _DIRNAME not in context:
            raise LaunchError(f"$(dirname) takes no argument and needs a launch file: {text!r}")
        return context[_DIRNAME]
    if kind == "eval":
        if len(args) != 1:
            raise LaunchError(f"$(eval ...) takes one expression (quote it): {text!r}")
        return str(_safe_eval(args[0]))
    raise LaunchError(f"substitution $({kind} ...) is not supported by this interpreter: {text!r}")


_DIRNAME = "\0dirname"  # the launch file's folder, in the substitution context

_COMPARE = {ast.Eq: lambda a, b: a == b, ast.NotEq: lambda a, b: a != b,
            ast.In: lambda a, b: a in b, ast.NotIn: lambda a, b: a not in b,
            ast.Lt: lambda a, b: a < b, ast.LtE: lambda a, b: a <= b,
            ast.Gt: lambda a, b: a > b, ast.GtE: lambda a, b: a >= b}


def _safe_eval(expression: str) -> Any:
    """A Python expression of literals, comparisons and boolean operators (what launch
    files use $(eval) for), evaluated without eval()."""
    try:
        tree = ast.parse(expression.strip(), mode="eval")
    except SyntaxError as error:
        raise LaunchError(f"$(eval {expression!r}): not a valid expression ({error.msg})") from None

    def value(node: ast.AST) -> Any:
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, (ast.Tuple, ast.List)):
            return tuple(value(e) for e in node.elts)
        if isinstance(node, ast.BoolOp):
            results = [value(v) for v in node.values]
            return all(results) if isinstance(node.op, ast.And) else any(results)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
            return not value(node.operand)
        if isinstance(node, ast.Compare):
            left = value(node.left)
            for op, right_node in zip(node.ops, node.comparators):
                right = value(right_node)
                if type(op) not in _COMPARE or not _COMPARE[type(op)](left, right):
                    if type(op) not in _COMPARE:
                        raise LaunchError(f"$(eval {expression!r}): operator not supported")
                    return False
                left = right
            return True
        raise LaunchError(f"$(eval {expression!r}): only literals, comparisons and and/or/not "
                          "are supported")

    return value(tree.body)


def condition(text: str, context: Mapping[str, str]) -> bool:
    value = substitute(str(text), context).strip().lower()
    if value in ("true", "1"):
        return True
    if value in ("false", "0"):
        return False
    raise LaunchError(f"condition {text!r} evaluates to {value!r}; expected true/false/1/0")


# ------------------------------------------------------------------------------ the file
_NODE_KEYS = {"pkg", "exec", "name", "namespace", "param", "ros_args", "if", "unless", "output",
              "launch-prefix"}


def _yaml_value(value: Any, context: Mapping[str, str]) -> Any:
    """A name/value parameter: strings are substituted, then read as YAML (as launch_ros
    does), so "$(var mode)" stays a string and "true" becomes a bool."""
    if isinstance(value, str):
        text = substitute(value, context)
        try:
            parsed = yaml.load(text, Loader=_SAFE_LOADER)  # noqa: S506 - a safe loader
        except yaml.YAMLError:
            return text
        return parsed if isinstance(parsed, (bool, int, float, list)) else text
    if isinstance(value, list):
        return [_yaml_value(v, context) for v in value]
    return value


def load(path: Path | str, arguments: Mapping[str, str] | None = None, *,
         params_dir: Path | str | None = None) -> list[ProcessSpec]:
    """The processes `ros2 launch <path> k:=v ...` would start, in file order.

    `params_dir`: where name/value parameters are written as parameter files (a temporary
    folder of the caller's choosing; launch_ros does the same)."""
    path = Path(path)
    try:
        document = yaml.load(path.read_text(), Loader=_SAFE_LOADER)  # noqa: S506 - a safe loader
    except (OSError, yaml.YAMLError) as error:
        raise LaunchError(f"launch file {path}: {error}") from None
    if not isinstance(document, dict) or not isinstance(document.get("launch"), list):
        raise LaunchError(f"launch file {path}: must be a mapping with a 'launch' list")
    given = dict(arguments or {})
    context: dict[str, str] = {_DIRNAME: str(path.resolve().parent)}
    declared: list[str] = []
    specs: list[ProcessSpec] = []
    for entry in document["launch"]:
        if not isinstance(entry, dict) or len(entry) != 1:
            raise LaunchError(f"launch file {path}: each entry must be one action, got {entry!r}")
        (action, body), = entry.items()
        if action == "arg":
            name = body["name"]
            declared.append(name)
            if name in given:
                context[name] = str(given[name])
            elif "default" in body:
                context[name] = substitute(str(body["default"]), context)
            else:
                raise LaunchError(f"launch argument {name!r} is required (no default)")
        elif action == "node":
            spec = _node(body, context, path, params_dir)
            if spec is not None:
                specs.append(spec)
        else:
            raise LaunchError(f"launch file {path}: action {action!r} is not supported by this "
                              "interpreter (arg, node)")
    unknown = sorted(set(given) - set(declared))
    if unknown:
        raise LaunchError(f"unknown launch argument(s) {', '.join(unknown)}; "
                          f"{path.name} declares {', '.join(declared)}")
    return specs


def _node(body: Mapping[str, Any], context: Mapping[str, str], path: Path,
          params_dir: Path | str | None) -> ProcessSpec | None:
    unknown = set(body) - _NODE_KEYS
    if unknown:
        raise LaunchError(f"launch file {path}: node keys {sorted(unknown)} are not supported")
    if "if" in body and not condition(body["if"], context):
        return None
    if "unless" in body and condition(body["unless"], context):
        return None
    package = substitute(str(body["pkg"]), context)
    executable = substitute(str(body["exec"]), context)
    name = substitute(str(body.get("name", executable)), context)
    argv = [str(find_executable(package, executable)), "--ros-args", "-r", f"__node:={name}"]
    prefix = shlex.split(substitute(str(body.get("launch-prefix") or ""), context))
    if body.get("namespace"):
        namespace = substitute(str(body["namespace"]), context)
        argv += ["-r", f"__ns:=/{namespace.strip('/')}"]
    files: list[str] = []
    for index, item in enumerate(body.get("param") or []):
        if "from" in item:
            files.append(substitute(str(item["from"]), context))
        elif "name" in item and "value" in item:
            key = substitute(str(item["name"]), context)
            value = _yaml_value(item["value"], context)
            if params_dir is None:
                raise LaunchError("name/value parameters need a params_dir to be written to")
            target = Path(params_dir) / f"{name}_{index}.yaml"
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(yaml.safe_dump({"/**": {"ros__parameters": {key: value}}}))
            files.append(str(target))
        else:
            raise LaunchError(f"launch file {path}: node {name}: param entries need 'from' or "
                              f"'name' and 'value', got {item!r}")
    order = find_package_share(PACKAGE) / WILDCARDS_FIRST
    if not files or Path(files[0]).resolve() != order.resolve():
        files.insert(0, str(order))   # a node's own entries win over `/**`, as compose layers them
    for file in files:
        argv += ["--params-file", file]
    if body.get("ros_args"):
        argv += shlex.split(substitute(str(body["ros_args"]), context))
    return ProcessSpec(name=name, argv=argv, package=package, executable=executable,
                       param_files=files, prefix=prefix)


# ------------------------------------------------------------------------------ generation
def generate(joints: list[str] | tuple[str, ...], *, robot: str = "itl_2dof", experiment: str = "paper",
             parameters: str | None = None, note: str = "") -> str:
    """A launch file for an arm with these joints, as launch/paper_experiment.launch.yaml is
    for the ITL arm: the plant, one reference generator and one joint controller per joint
    (or the computed-torque node), every node with the same parameter layers. `parameters`:
    one more file every node takes last (e.g. "$(dirname)/ur5.parameters.yaml", the composed
    experiment with its generated references and gains). The node list comes from `joints`,
    so no launch file is kept by hand per robot (docs/robots.md)."""
    layers = ["*order", "*robot", "*controller", "*experiment", "*scenario"] + (["*parameters"] if parameters else [])
    lines = [
        f"# Generated by nbc for {robot} ({len(joints)} joints: {', '.join(joints)}){note}.",
        "# The plant, a reference generator and a controller per joint, or the computed-torque",
        "# node: `ros2 launch` runs it, and `nbc run` interprets it (app/launch_file.py).",
        "launch:",
        '- arg: {name: controller, default: neural, description: "neural | pid | computed_torque | a file of config/controllers"}',
        '- arg: {name: mode, default: lockstep, description: "lockstep | realtime"}',
        f'- arg: {{name: robot, default: {robot}, description: "config/robots/<robot>.yaml"}}',
        f'- arg: {{name: experiment, default: {experiment}, description: "config/experiments/<experiment>.yaml"}}',
        '- arg: {name: scenario, default: nominal, description: "config/scenarios/<scenario>.yaml"}',
        '- arg: {name: controllers_use_sim_time, default: "true", description: "false: the joint controllers do not subscribe to /clock"}',
        '- arg: {name: background_nice, default: "10", description: "niceness of the reference generators in lockstep (they publish ahead, so they can yield the CPU to the loop; in realtime they run at SCHED_FIFO thread_priority, as the loop does)"}',
        '- arg: {name: plant, default: plant_sim, description: "the plant side, run as the node plant_sim: plant_sim (the simulated arm), udp_bridge or ros2_control_bridge (your arm: realtime only, mode:=realtime; it starts disarmed, arm it with ~/arm; docs/hardware_bridge.md)"}',
        '- arg: {name: robot_file, default: "$(find-pkg-share neural_block_control)/config/robots/$(var robot).yaml"}',
        '- arg: {name: controller_file, default: "$(find-pkg-share neural_block_control)/config/controllers/$(var controller).yaml"}',
        '- arg: {name: experiment_file, default: "$(find-pkg-share neural_block_control)/config/experiments/$(var experiment).yaml"}',
        '- arg: {name: scenario_file, default: "$(find-pkg-share neural_block_control)/config/scenarios/$(var scenario).yaml"}',
        "",
        "- node:",
        "    pkg: neural_block_control",
        "    exec: $(var plant)",
        "    name: plant_sim",
        "    param:",
        f'    - &order {{from: "$(find-pkg-share {PACKAGE})/{WILDCARDS_FIRST}"}}',
        '    - &robot {from: "$(var robot_file)"}',
        '    - &controller {from: "$(var controller_file)"}',
        '    - &experiment {from: "$(var experiment_file)"}',
        '    - &scenario {from: "$(var scenario_file)"}',
        *([f'    - &parameters {{from: "{parameters}"}}'] if parameters else []),
        '    - {name: mode, value: "$(var mode)"}',
    ]
    for joint in joints:
        lines += ["", "- node:", "    pkg: neural_block_control", "    exec: reference_generator",
                  f"    name: {joint}_reference", '    launch-prefix: "nice -n $(var background_nice)"',
                  f"    param: [{', '.join(layers)}, {{name: mode, value: \"$(var mode)\"}}, {{name: use_sim_time, value: true}}]"]
    for joint in joints:
        lines += ["", "- node:", "    pkg: neural_block_control", "    exec: joint_controller",
                  f"    name: {joint}_controller",
                  "    unless: \"$(eval '\\\"$(var controller)\\\" == \\\"computed_torque\\\"')\"",
                  f"    param: [{', '.join(layers)}, {{name: mode, value: \"$(var mode)\"}}, "
                  "{name: use_sim_time, value: \"$(var controllers_use_sim_time)\"}]"]
    lines += ["", "- node:", "    pkg: neural_block_control", "    exec: computed_torque_controller",
              "    name: computed_torque_controller",
              "    if: \"$(eval '\\\"$(var controller)\\\" == \\\"computed_torque\\\"')\"",
              f"    param: [{', '.join(layers)}, {{name: mode, value: \"$(var mode)\"}}, {{name: use_sim_time, value: true}}]"]
    return "\n".join(lines) + "\n"
