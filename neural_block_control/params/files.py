"""Parameter files in ROS 2 form (`node: ros__parameters: {...}`), merged in order.

The same files feed `--ros-args --params-file` of the nodes and the in-process runner, so a
run in one process and a run over DDS see the same values. Nested mappings become dotted
names (`ekf1: {q: ..}` is `ekf1.q`), as rcl's YAML parser does; `/**` applies to every node.
"""
from __future__ import annotations

import functools
import os
import re
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

WILDCARD = "/**"
Params = dict[str, dict[str, Any]]


class _Loader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # type: ignore[misc]
    """YAML 1.1 (PyYAML) reads 1e-6 or 9.0e5 as strings; rcl's parameter parser reads them
    as doubles. This loader does as rcl does, so a file means the same to both. It parses with
    libyaml where PyYAML has it (the PyPI wheels do): an experiment reads a dozen files, and
    the pure-Python parser took ~20 ms for each."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)(?:[eE][-+]?[0-9]+)?$"
               r"|^[-+]?\.(?:inf|Inf|INF)$|^\.(?:nan|NaN|NAN)$"),
    list("-+0123456789."),
)


def _yaml(text: str) -> Any:
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass


#: parsed parameter files by their text: composing one experiment reads the same dozen files
#: through several paths, and a session of runs (the tests, `nbc tune`) reads them again for
#: each. Keyed by the text itself, so an edited file is parsed again.
_PARSED: dict[str, Any] = {}
_PARSED_MAX = 256


def _parsed(text: str) -> Any:
    """The document `text` holds, as a fresh copy (callers own what they are given)."""
    try:
        document = _PARSED[text]
    except KeyError:
        document = _yaml(text)
        if len(_PARSED) >= _PARSED_MAX:
            _PARSED.clear()
        _PARSED[text] = document
    return _copy(document)


def _copy(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_copy(v) for v in value]
    return value


def package_share() -> Path:
    """The folder holding config/, launch/ and urdf/: the source tree when run from it, else
    the installed share/neural_block_control (a colcon or pip install)."""
    override = os.environ.get("NBC_SHARE_DIR")
    if override:
        return Path(override)
    import sys

    return _installed_share(sys.prefix, os.environ.get("AMENT_PREFIX_PATH", ""))


@functools.lru_cache(maxsize=8)
def _installed_share(prefix: str, ament_prefix_path: str) -> Path:
    """package_share() without the override, looked up once per prefix path: every parameter
    file and URDF a composition reads asks for it (a resolve and three stats each time)."""
    source = Path(__file__).resolve().parents[2]
    if (source / "config").is_dir() and (source / "package.xml").is_file():
        return source
    for base in [prefix, *ament_prefix_path.split(os.pathsep)]:
        candidate = Path(base) / "share" / "neural_block_control"
        if (candidate / "config").is_dir():
            return candidate
    raise FileNotFoundError("cannot find share/neural_block_control (config/, urdf/); set NBC_SHARE_DIR")


def config_dir() -> Path:
    return package_share() / "config"


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def _node_key(name: str) -> str:
    return name if name == WILDCARD else name.lstrip("/")


def read_parameter_file(path: Path | str) -> Params:
    """{node: {dotted_name: value}} from one file; the error names the file and what is wrong."""
    path = Path(path)
    try:
        document = _parsed(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"parameter file {path}: does not exist") from None
    except yaml.YAMLError as error:
        raise ValueError(f"parameter file {path}: not valid YAML ({error})") from None
    if document is None:
        return {}
    if not isinstance(document, Mapping):
        raise ValueError(f"parameter file {path}: must map node names to 'ros__parameters'")
    result: Params = {}
    for node, body in document.items():
        if not isinstance(body, Mapping) or "ros__parameters" not in body:
            raise ValueError(f"parameter file {path}: node {node!r} has no 'ros__parameters' mapping")
        params = body["ros__parameters"] or {}
        if not isinstance(params, Mapping):
            raise ValueError(f"parameter file {path}: {node}.ros__parameters must be a mapping")
        result.setdefault(_node_key(str(node)), {}).update(flatten(params))
    return result


def merge(*layers: Params) -> Params:
    merged: Params = {}
    for layer in layers:
        for node, params in layer.items():
            merged.setdefault(node, {}).update(params)
    return merged


def load(paths: Iterable[Path | str]) -> Params:
    return merge(*(read_parameter_file(p) for p in paths))


def parse_overrides(items: Iterable[str], node: str | None = None) -> Params:
    """`--set` strings into a parameter layer, the value read as a parameter file reads it
    (rcl's rules: 1e-6 is a number). `node.param=value`; with `node` given (a command about
    one node), `param=value` or `node.param=value`."""
    layer: Params = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if node is not None:
            if not sep or not key:
                raise ValueError(f"--set {item!r}: expected parameter=value, e.g. ekf1.q=0.02")
            name = key[len(node) + 1:] if key.startswith(node + ".") else key
            target = node
        else:
            if not sep or "." not in key:
                raise ValueError(f"--set {item!r}: expected node.parameter=value, e.g. shoulder_controller.k1=0.4")
            target, name = key.split(".", 1)
        try:
            value = _yaml(text)
        except yaml.YAMLError:
            raise ValueError(f"--set {item!r}: the value is not valid YAML") from None
        layer.setdefault(_node_key(target), {})[name] = value
    return layer


def for_node(params: Params, node: str, declared: Iterable[str] | None = None) -> dict[str, Any]:
    """One node's values: the `/**` entries it declares, then its own (which win)."""
    names = None if declared is None else set(declared)
    values = {k: v for k, v in params.get(WILDCARD, {}).items() if names is None or k in names}
    values.update(params.get(_node_key(node), {}))
    return values


def dump(params: Params) -> str:
    """The merged parameters as one ROS parameter file (what a run actually used)."""
    document = {node: {"ros__parameters": dict(sorted(values.items()))}
                for node, values in sorted(params.items())}
    return yaml.safe_dump(document, sort_keys=False)
