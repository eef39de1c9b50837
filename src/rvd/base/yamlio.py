"""YAML in and out, one home: the loader of every YAML the project takes, the writers of all it writes.

PyYAML resolves scalars by YAML 1.1 rules, under which ``1.0e9``, ``2e2`` and ``1e-3`` are
strings (YAML 1.1 wants a dot and a signed exponent: ``1.0e+9``). rcl's parameter-file
parser, and YAML 1.2, read them as numbers; :func:`load` does too, so a scenario file means
the same to ``rvd-sim`` and to the nodes. Everything a file can do wrong (missing, a
directory, not text, not YAML, nested beyond reason) becomes a :class:`YamlError` naming
the file, never a traceback.
"""
from __future__ import annotations

import copy
import functools
import re
from pathlib import Path
from typing import Any

import yaml

#: The largest file read as a configuration [B]; a scenario is a few kB.
MAX_BYTES = 4 * 1024 * 1024
#: Deepest nesting of mappings and sequences accepted (a scenario is 4 deep).
MAX_DEPTH = 32

_FLOAT_12 = re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                          |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                          |[-+]?\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                          |[-+]?\.(?:inf|Inf|INF)
                          |\.(?:nan|NaN|NAN))$""", re.X)


class YamlError(ValueError):
    """A YAML text or file cannot be read; the message names it and says why."""


class _Loader(yaml.SafeLoader):
    """SafeLoader whose floats follow YAML 1.2 (``1e9``, ``2e2``, ``1.0e9`` are numbers)."""


# Replace the float resolver for the characters a float can start with (the YAML 1.1 one
# stays for nothing: ours accepts everything it accepted).
_Loader.yaml_implicit_resolvers = {k: [r for r in v if r[0] != "tag:yaml.org,2002:float"]
                                   for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_12, list("-+0123456789."))


def _depth_ok(node, limit: int) -> bool:
    """True when the composed node tree is at most ``limit`` levels deep (iterative: no recursion)."""
    stack = [(node, 1)]
    while stack:
        n, d = stack.pop()
        if d > limit:
            return False
        if isinstance(n, yaml.MappingNode):
            stack.extend((v, d + 1) for _, v in n.value)
        elif isinstance(n, yaml.SequenceNode):
            stack.extend((v, d + 1) for v in n.value)
    return True


def loads(text: str, name: str = "<yaml>") -> Any:
    """Parse one YAML document; YamlError (naming ``name``) on anything but plain data."""
    loader = _Loader(text)               # composed once, checked, then constructed from that tree
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        if not _depth_ok(node, MAX_DEPTH):
            raise YamlError(f"{name}: nested too deeply (more than {MAX_DEPTH} levels)")
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        raise YamlError(f"{name}: not valid YAML: {_one_line(exc)}") from None
    except RecursionError:
        raise YamlError(f"{name}: nested too deeply (more than {MAX_DEPTH} levels)") from None
    finally:
        loader.dispose()


def load(path: str | Path) -> Any:
    """Read and parse a YAML file; YamlError for a missing file, a directory, binary data, bad YAML."""
    p = Path(path)
    try:
        if p.is_dir():
            raise YamlError(f"{p}: is a directory, not a YAML file")
        with open(p, "rb") as f:
            raw = f.read(MAX_BYTES + 1)          # never more, even from a file that grows as it is read
    except FileNotFoundError:
        raise YamlError(f"{p}: no such file") from None
    except PermissionError:
        raise YamlError(f"{p}: permission denied") from None
    except OSError as exc:
        raise YamlError(f"{p}: cannot be read: {exc.strerror or exc}") from None
    if len(raw) > MAX_BYTES:
        raise YamlError(f"{p}: more than {MAX_BYTES} bytes is too large for a configuration file")
    return copy.deepcopy(_parsed(raw, str(p)))   # the caller's copy: the cached document stays as parsed


@functools.lru_cache(maxsize=8)
def _parsed(raw: bytes, name: str) -> Any:
    """The document of these bytes. The last ones are kept, by their bytes (a file read again unchanged is
    not parsed again, a changed one always is, whatever its time stamps; lru_cache is thread-safe and keeps
    no refusal): demo.sh's parser reads a run's file four times, and with one parse per document a DDS
    campaign run's parsing went from 0.53 to 0.12 s (cProfile of a lane, 3 runs, docs/benchmarks.md)."""
    if b"\x00" in raw:
        raise YamlError(f"{name}: binary data, not a YAML text file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise YamlError(f"{name}: not UTF-8 text (byte {exc.start})") from None
    return loads(text, name)


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())


class _NoAliasDumper(yaml.SafeDumper):
    """SafeDumper that never writes anchors and aliases (rcl's parameter parser refuses them)."""

    def ignore_aliases(self, data) -> bool:
        return True


def dumps(data: Any) -> str:
    """YAML text of plain data, block style, keys in their order, no aliases (what rcl reads)."""
    return yaml.dump(data, Dumper=_NoAliasDumper, sort_keys=False, default_flow_style=False)


# --- rosbag2's metadata (yaml-cpp's layout), read fast ----------------------------------------

class _YamlCppDumper(_NoAliasDumper):
    """Indents a sequence under its key (``key:\n  - item``), as yaml-cpp (rosbag2's emitter) does."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        super().increase_indent(flow, False)


def dumps_yaml_cpp(data: Any) -> str:
    """Block-style YAML of plain data in yaml-cpp's layout, no line folding, without a trailing
    newline (``YAML::Dump``: what rosbag2 writes in ``metadata.yaml`` and its MCAP record)."""
    text = yaml.dump(data, Dumper=_YamlCppDumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=1 << 30)
    return text.removesuffix("\n...\n").rstrip("\n")


_FAST_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_FAST_ERRORS = (yaml.YAMLError, RecursionError, UnicodeDecodeError, ValueError)


def loads_fast(text: str, name: str = "<yaml>") -> Any:
    """A large machine-written document (a bag's metadata: no YAML-1.2-only scalars) parsed by
    libyaml; what libyaml refuses goes to :func:`loads`, which names the fault (YamlError)."""
    try:
        return yaml.load(text, Loader=_FAST_LOADER)
    except _FAST_ERRORS:
        return loads(text, name)


def load_fast(path: Path) -> Any:
    """:func:`loads_fast` of a file; an unusual file goes to :func:`load` (YamlError)."""
    try:
        raw = path.read_bytes() if path.is_file() and path.stat().st_size <= MAX_BYTES else None
        if raw is not None and b"\x00" not in raw:
            return yaml.load(raw.decode("utf-8"), Loader=_FAST_LOADER)
    except (OSError, *_FAST_ERRORS):
        pass
    return load(path)
