"""Scenario text: YAML read with the safe loader (size-limited, no duplicate keys) and
dumped, and the field paths of ``--set`` (``obstacles.spheres[2].radius``)."""

from __future__ import annotations

import copy
import re
from pathlib import Path
from typing import Any

import yaml

from kbplan.errors import KbplanError, OverrideSyntaxError, ScenarioError

MAX_FILE_BYTES = 1_000_000
MAX_YAML_NODES = 1_000_000  # after expanding aliases: a "billion laughs" file is refused


def read_yaml(path: Path) -> Any:
    """Read a YAML file with the safe loader, size-limited; errors say where."""
    try:
        size = path.stat().st_size
    except OSError as err:
        raise KbplanError(f"{path}: cannot read the file ({err.strerror})") from None
    if path.is_dir():
        raise KbplanError(f"{path}: is a folder, not a scenario file")
    if size > MAX_FILE_BYTES:
        raise ScenarioError(str(path), [
            f"(file): {size} bytes is larger than the {MAX_FILE_BYTES} bytes allowed"])
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ScenarioError(str(path), ["(file): not UTF-8 text"]) from None
    return parse_yaml(text, str(path))


class _NoDuplicateKeys:
    """Refuses duplicate keys (YAML would silently keep the last one)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: dict[Any, yaml.Mark] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                first = seen.setdefault(key, key_node.start_mark)
            except TypeError:  # unhashable: the base class reports it
                continue
            if first is not key_node.start_mark:
                raise yaml.MarkedYAMLError(
                    "while constructing a mapping", node.start_mark,
                    f"duplicate key {key!r} (first given at line {first.line + 1})",
                    key_node.start_mark)
        return super().construct_mapping(node, deep=deep)  # type: ignore[misc]


class _Loader(_NoDuplicateKeys, yaml.SafeLoader):
    """The safe loader, refusing duplicate keys."""


#: libyaml's emitter where PyYAML has it: the same text as the pure-Python safe dumper
#: (tested on every shipped scenario and sweep case; a sweep case's hash is of this text),
#: five times faster
DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)

#: the same with libyaml's parser (ten times faster) where PyYAML has it; a document it
#: refuses is read again by the pure-Python loader, whose messages the errors quote
_CLoader = (type("_CLoader", (_NoDuplicateKeys, yaml.CSafeLoader), {})
            if getattr(yaml, "__with_libyaml__", False) else None)


def _expanded_size(node: yaml.Node, memo: dict[int, int], active: set[int]) -> int:
    """Nodes in the document with every alias expanded (shared nodes counted each time)."""
    key = id(node)
    if key in memo:
        return memo[key]
    if key in active:
        raise yaml.MarkedYAMLError(None, None, "an alias refers to its own anchor (a "
                                   "recursive structure)", node.start_mark)
    active.add(key)
    n = 1
    if isinstance(node, yaml.SequenceNode):
        n += sum(_expanded_size(v, memo, active) for v in node.value)
    elif isinstance(node, yaml.MappingNode):
        n += sum(_expanded_size(k, memo, active) + _expanded_size(v, memo, active)
                 for k, v in node.value)
    active.discard(key)
    memo[key] = n = min(n, MAX_YAML_NODES + 1)
    return n


def _load_yaml(text: str) -> Any:
    if _CLoader is not None:
        try:
            return _load_with(_CLoader, text)
        except (yaml.YAMLError, RecursionError):
            pass  # read again below, for the pure-Python loader's message
    return _load_with(_Loader, text)


def _load_with(loader_class: type, text: str) -> Any:
    loader = loader_class(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        if _expanded_size(node, {}, set()) > MAX_YAML_NODES:
            raise yaml.MarkedYAMLError(None, None, f"the document expands to more than "
                                       f"{MAX_YAML_NODES} nodes through aliases (*name)",
                                       node.start_mark)
        return loader.construct_document(node)
    finally:
        loader.dispose()


def parse_yaml(text: str, source: str) -> Any:
    try:
        return _load_yaml(text)
    except RecursionError:
        raise ScenarioError(source, ["(yaml): nested too deeply"]) from None
    except yaml.constructor.ConstructorError as err:
        mark = err.problem_mark
        where = f"line {mark.line + 1}" if mark else "somewhere"
        raise ScenarioError(source, [
            f"(yaml, {where}): {err.problem}; only plain YAML (mappings, lists, numbers, "
            "strings) is allowed"]) from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "unknown place"
        problem = getattr(err, "problem", None) or str(err)
        kind = "yaml" if type(err) is yaml.MarkedYAMLError else "yaml syntax"  # ours: not syntax
        raise ScenarioError(source, [f"({kind}, {where}): {problem}"]) from None


_PATH_PART = re.compile(r"^([^.\[\]]+)((?:\[\d+\])*)$")


def parse_field_path(key: str) -> list[str | int] | None:
    """'obstacles.spheres[0].center[1]' -> ['obstacles', 'spheres', 0, 'center', 1]; None when
    the path is malformed."""
    out: list[str | int] = []
    for part in key.strip().split("."):
        m = _PATH_PART.match(part)
        if m is None:
            return None
        out.append(m.group(1))
        out.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return out


def _path_text(parts: list[str | int]) -> str:
    s = ""
    for p in parts:
        s += f"[{p}]" if isinstance(p, int) else (f".{p}" if s else p)
    return s


def get_field(data: Any, key: str) -> Any:
    """The value at a field path (as :func:`apply_overrides` takes it) of a raw mapping;
    KeyError naming the first missing part."""
    parts = parse_field_path(key)
    if parts is None:
        raise KeyError(key)
    node = data
    for i, part in enumerate(parts):
        if isinstance(part, int):
            ok = isinstance(node, list) and part < len(node)
        else:
            ok = isinstance(node, dict) and part in node
        if not ok:
            raise KeyError(_path_text(parts[:i + 1]))
        node = node[part]
    return node


def apply_overrides(data: dict, sets: list[str], source: str = "--set") -> dict:
    """Apply ``key.path=value`` overrides (value parsed as YAML) to a raw scenario mapping.

    A part of the path may index a list given in the scenario: ``obstacles.spheres[0].radius``,
    ``task.goal.payload[1]``. Missing mappings on the way are created; lists are not.
    """
    data = copy.deepcopy(data)
    problems = []
    syntax = []  # malformed --set: usage errors (exit 2)
    for item in sets:
        key, sep, raw = item.partition("=")
        parts = parse_field_path(key) if sep else None
        if not sep or not key.strip():
            syntax.append(f"--set {item!r}: expected key.path=value")
            continue
        if parts is None:
            syntax.append(f"--set {key}: not a field path (names joined by '.', list "
                          "entries as name[0])")
            continue
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            syntax.append(f"--set {key}: cannot parse the value {raw!r} as YAML")
            continue
        node: Any = data
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            if isinstance(part, int):
                if not isinstance(node, list):
                    problems.append(f"--set {key}: {_path_text(parts[:i])} is not a list given "
                                    "in the scenario (set the whole list instead)")
                    break
                if part >= len(node):
                    problems.append(f"--set {key}: {_path_text(parts[:i])} has {len(node)} "
                                    f"entries; index {part} is out of range")
                    break
            elif not isinstance(node, dict):
                hint = f" (a list: write {_path_text(parts[:i])}[0])" \
                    if isinstance(node, list) else ""
                problems.append(f"--set {key}: {_path_text(parts[:i])} is not a mapping{hint}")
                break
            if last:
                node[part] = value
                break
            nxt = node[part] if isinstance(part, int) else node.get(part)
            if nxt is None:
                if isinstance(parts[i + 1], int):
                    problems.append(f"--set {key}: {_path_text(parts[:i + 1])} is not a list "
                                    "given in the scenario (set the whole list instead)")
                    break
                nxt = {}
                node[part] = nxt
            node = nxt
    if syntax:
        raise OverrideSyntaxError(source, syntax + problems)
    if problems:
        raise ScenarioError(source, problems)
    return data


def in_mapping(data: dict, key: str) -> bool:
    """Whether the field path ``key`` (``column.mass``, ``column.pivot[1]``) is set in
    ``data``."""
    node: Any = data
    for name in key.split("."):
        name = name.split("[", 1)[0]
        if not isinstance(node, dict) or name not in node:
            return False
        node = node[name]
    return True
