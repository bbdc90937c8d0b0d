"""Reading the user's files with one-line errors: the one place that turns I/O and syntax
problems into ``ConfigError`` (experiments, ball presets, calibration, design, marker files).

Every YAML file goes through :func:`read_yaml`, a safe loader with limits, so that no file can
make a command hang, eat the memory or end in a traceback:

* at most ``MAX_FILE_BYTES`` are read (:func:`read_text`, also for JSON and text files);
* the nesting of sequences and mappings is at most ``MAX_DEPTH`` levels deep;
* aliases (``*name``) may repeat an anchored node, but the document with every alias expanded
  holds at most ``MAX_NODES`` nodes, and an alias inside the node it names is refused;
* a key may appear only once in a mapping (both lines are named);
* a value no Python type holds (a date 2020-02-30, an integer of 5,000 digits) is refused.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from ballbal.errors import ConfigError

#: The largest file read (bytes): experiments, calibrations and designs are a few kB; a
#: YAML file of this size parses in about a second.
MAX_FILE_BYTES = 64 * 1024
#: The deepest nesting of sequences and mappings in a YAML file.
MAX_DEPTH = 32
#: The most nodes of a YAML document with every alias expanded.
MAX_NODES = 100_000


def read_text(path: str | Path) -> str:
    """The UTF-8 text of a file of at most ``MAX_FILE_BYTES``; anything else is a ConfigError
    (no such file, a directory, too large, unreadable, not UTF-8)."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(path, "", "is a directory, expected a file")
    try:
        with path.open("rb") as file:
            data = file.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(path, "", "no such file") from None
    except OSError as error:
        raise ConfigError(path, "", f"cannot read: {error.strerror or error}") from None
    if len(data) > MAX_FILE_BYTES:
        size = path.stat().st_size if path.is_file() else len(data)
        raise ConfigError(path, "", f"the file is too large ({_size(size)}); ballbal reads "
                                    f"files of up to {_size(MAX_FILE_BYTES)}")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ConfigError(path, "", f"not UTF-8 text (byte 0x{data[error.start]:02x} at offset "
                                    f"{error.start})") from None


def _size(n_bytes: int) -> str:
    return f"{n_bytes / 1024**2:.1f} MiB" if n_bytes >= 1024**2 else f"{n_bytes / 1024:.0f} KiB"


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file with the limits above; every problem, and an empty file, is a
    one-line ConfigError naming the file (and the key path or line where known)."""
    text = read_text(path)
    loader = None
    try:
        loader = _LimitedLoader(text, str(path))  # (checks the characters)
        data = loader.get_single_data()
    except yaml.YAMLError as error:
        raise ConfigError(path, "", f"YAML syntax error {_syntax_message(error)}") from None
    except (ValueError, OverflowError) as error:  # e.g. a date 2020-02-30, a huge integer
        raise ConfigError(path, "", f"a value cannot be read: {str(error).splitlines()[0]}") from None
    finally:
        if loader is not None:
            loader.dispose()
    if data is None:
        raise ConfigError(path, "", "the file is empty")
    return data


def _syntax_message(error: yaml.YAMLError) -> str:
    mark = getattr(error, "problem_mark", None)
    problem = getattr(error, "problem", None) or str(error).splitlines()[0]
    return f"at line {mark.line + 1}, column {mark.column + 1}: {problem}" if mark else f"({problem})"


def _line(node_or_event: Any) -> int:
    return node_or_event.start_mark.line + 1


class _LimitedLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that composes within ``MAX_DEPTH`` and ``MAX_NODES`` and refuses
    duplicate keys, raising ``ConfigError`` with the key path of the offending node."""

    def __init__(self, text: str, file: str) -> None:
        super().__init__(text)
        self.file = file
        self.key_path: list[str | int] = []
        self.expanded = 0  # nodes so far, with the aliases expanded

    def fail(self, line: int, message: str) -> ConfigError:
        path = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in self.key_path if p != "")
        path = path.lstrip(".")
        path = path if len(path) <= 60 else path[:57] + "..."
        return ConfigError(self.file, path, f"line {line}: {message}")

    def compose_node(self, parent: Any, index: Any) -> Any:
        self.key_path.append(_path_part(parent, index))
        try:
            if self.check_event(yaml.AliasEvent):
                self._count_alias(self.peek_event())
                return super().compose_node(parent, index)
            if len(self.key_path) > MAX_DEPTH:
                raise self.fail(_line(self.peek_event()),
                                f"nested deeper than {MAX_DEPTH} levels; the most allowed")
            start = self.expanded
            self._count(1, self.peek_event())
            node = super().compose_node(parent, index)
            node.expanded_size = self.expanded - start
            if isinstance(node, yaml.MappingNode):
                self._refuse_duplicate_keys(node)
            return node
        finally:
            self.key_path.pop()

    def _count_alias(self, event: Any) -> None:
        node = self.anchors.get(event.anchor)
        if node is None:
            return  # the composer reports the undefined alias
        size = getattr(node, "expanded_size", None)
        if size is None:
            raise self.fail(_line(event), f"the alias *{event.anchor} lies inside the node it "
                                          "names (a recursive structure); not allowed")
        self._count(size, event)

    def _count(self, nodes: int, event: Any) -> None:
        self.expanded += nodes
        if self.expanded > MAX_NODES:
            raise self.fail(_line(event), f"the document expands to more than {MAX_NODES} "
                                          "values (through aliases); the most allowed")

    def _refuse_duplicate_keys(self, node: yaml.MappingNode) -> None:
        first: dict[tuple[str, str], int] = {}
        for key, _ in node.value:
            if not isinstance(key, yaml.ScalarNode) or key.tag == "tag:yaml.org,2002:merge":
                continue
            identity = (key.tag, key.value)
            if identity in first:
                self.key_path.append(key.value)
                raise self.fail(_line(key), f"duplicate key (first on line {first[identity]}); "
                                            "a key may appear once per mapping")
            first[identity] = _line(key)


def _path_part(parent: Any, index: Any) -> str | int:
    """The key path element of the node composed under ``parent`` at ``index``."""
    if isinstance(parent, yaml.SequenceNode):
        return index
    if isinstance(parent, yaml.MappingNode) and isinstance(index, yaml.ScalarNode):
        return index.value
    return "" if parent is None else "<key>"


class _HandDumper(yaml.SafeDumper):
    """Multi-line strings (a description) as literal blocks, as written by hand."""


_HandDumper.add_representer(str, lambda dumper, value: dumper.represent_scalar(
    "tag:yaml.org,2002:str", value, style="|" if "\n" in value else None))


def dump_yaml(data: Any) -> str:
    """YAML text of ``data`` as a person writes it: keys in their order, short lists and
    mappings of scalars on one line, multi-line strings as literal blocks."""
    return yaml.dump(data, Dumper=_HandDumper, sort_keys=False, default_flow_style=None,
                     allow_unicode=True)
