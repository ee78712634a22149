"""ROS 2 parameter files and ``-p`` values read the way rcl reads them, with bounded work.

The nodes get ``--params-file`` and ``-p name:=value`` through rcl's own YAML parser
(``rcl_yaml_param_parser``, inside ``rclpy.init``); ``fso design``/``simulate``/``launch``
read the same files here. Both must accept and refuse the same files and give every
value the same type, so this module does not use PyYAML's YAML 1.1 resolver (which reads
``1.0e300`` and ``1e3`` as strings, ``1:30`` as 90 and ``~`` as null) but only its event
parser (libyaml, as rcl) and resolves every scalar with rcl's rule, measured against rcl
itself in ``test/test_adversarial_inputs.py``:

1. a single- or double-quoted scalar, or one tagged ``!!str``, is a string;
2. otherwise exactly ``Y y yes Yes YES true True TRUE on On ON`` is true and
   ``N n no No NO false False FALSE off Off OFF`` is false;
3. otherwise, if C ``strtoll(text, base 0)`` consumes the whole text without overflow, an
   integer (decimal, ``0x`` hexadecimal, leading-``0`` octal: ``010`` is 8);
4. otherwise ``.nan .NaN .NAN [+-].inf .Inf .INF`` are NaN/infinity, and if C ``strtod``
   consumes the whole text without ``ERANGE``, a double (``1e3``, ``1.``, ``.5``, ``08``,
   ``0x1p3``, ``inf``, ``nan``, an integer beyond int64); a value that overflows (``2e308``)
   or falls below the smallest normal double (``1e-310``) is not a double;
5. otherwise a string (``~``, ``null``, ``1_000``, ``0o10``, ``0b10``, dates, ``1e999``).

The C functions are glibc's, called through ctypes: rcl's parser calls the same ones, so
the two agree on every corner of the number syntax by construction.

An empty plain value is refused (rcl: "No value"); a sequence must be flat, non-empty and of
one type (rcl refuses mixed types, and a node cannot declare an empty array). Beyond rcl,
and so that no file means something other than it says, these are refused too, each naming
its line: anchors and aliases (rcl refuses aliases and ignores anchors; refusing both also
bounds the work of a "billion laughs" file), tags other than ``!!str`` (rcl ignores them, so
``!!float 1`` would be an integer), duplicate keys at any level, including a dotted key that
repeats a nested one (rcl keeps the later value, and merges duplicate node sections), more
than one YAML document (rcl merges them), text that is not UTF-8, and files larger than
:data:`MAX_FILE_BYTES` or nested deeper than :data:`MAX_DEPTH`.
"""

from __future__ import annotations

import ctypes
import os
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator, Union

from fso_ros.errors import ParameterError

if TYPE_CHECKING:
    import yaml  # imported where a file is parsed: a command that reads none (fso params, fso link) skips it

#: A parameter file is a few kilobytes (config/paper.yaml: 3 KB); this bounds the parse to well under a second.
MAX_FILE_BYTES = 1 << 20
#: Section, ros__parameters and the parameter's own levels need 4; rcl accepts any depth.
MAX_DEPTH = 16
#: YAML events of one file (a 1 MiB file of one-character scalars has about 500,000).
MAX_EVENTS = 500_000

_STR_TAG = "tag:yaml.org,2002:str"
_TRUE = frozenset(("Y", "y", "yes", "Yes", "YES", "true", "True", "TRUE", "on", "On", "ON"))
_FALSE = frozenset(("N", "n", "no", "No", "NO", "false", "False", "FALSE", "off", "Off", "OFF"))
_YAML_SPECIAL_FLOATS = frozenset((".nan", ".NaN", ".NAN", ".inf", ".Inf", ".INF", "+.inf", "+.Inf", "+.INF",
                                  "-.inf", "-.Inf", "-.INF"))
_ERANGE = 34

Scalar = Union[bool, int, float, str]


@dataclass
class Entry:
    """One key of a YAML mapping: its value (a scalar, a list of scalars or a nested mapping) and line."""

    value: Any
    #: 1-based line of the key in the file.
    line: int


_libc: Any = None


def _c_library() -> Any:
    global _libc
    if _libc is None:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.strtoll.restype = ctypes.c_longlong
        libc.strtoll.argtypes = [ctypes.c_char_p, ctypes.POINTER(ctypes.c_void_p), ctypes.c_int]
        libc.strtod.restype = ctypes.c_double
        libc.strtod.argtypes = [ctypes.c_char_p, ctypes.POINTER(ctypes.c_void_p)]
        _libc = libc
    return _libc


def _c_parse(text: str, integer: bool) -> int | float | None:
    """C ``strtoll(text, base 0)`` or ``strtod(text)``: the value if it consumed all of ``text`` without ERANGE."""
    raw = text.encode("utf-8", "surrogateescape")
    if not raw or b"\0" in raw:
        return None
    libc = _c_library()
    buffer = ctypes.create_string_buffer(raw)
    end = ctypes.c_void_p()
    ctypes.set_errno(0)
    value = libc.strtoll(buffer, ctypes.byref(end), 0) if integer else libc.strtod(buffer, ctypes.byref(end))
    errno = ctypes.get_errno()
    consumed = (end.value or 0) - ctypes.addressof(buffer)
    if errno != 0 or consumed != len(raw):
        return None
    return int(value) if integer else float(value)


def scalar_value(text: str, quoted: bool = False, tag: str | None = None) -> Scalar:
    """The typed value rcl gives a scalar (module docstring, rules 1-5)."""
    if quoted or tag == _STR_TAG:
        return text
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    integer = _c_parse(text, integer=True)
    if integer is not None:
        return integer
    if text in _YAML_SPECIAL_FLOATS:
        # rcl skips the sign and the dot and hands 'nan'/'inf' to strtod, then applies the sign
        number = _c_parse(text.lstrip("+-."), integer=False)
        if number is not None:
            return -number if text.startswith("-") else number
    number = _c_parse(text, integer=False)
    if number is not None:
        return number
    return text


def _yaml_error_text(exc: yaml.YAMLError, data: bytes) -> str:
    """One line for a PyYAML/libyaml error (their own text spans several lines)."""
    import yaml

    if isinstance(exc, yaml.reader.ReaderError):
        line = data[: max(exc.position, 0)].count(b"\n") + 1
        return f"{exc.reason} at line {line} (byte {exc.position})"
    if isinstance(exc, yaml.MarkedYAMLError):
        problem = exc.problem or exc.context or "invalid YAML"
        mark = exc.problem_mark or exc.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        context = f" ({exc.context})" if exc.context and exc.problem else ""
        return f"{problem}{context}{where}"
    return " ".join(str(exc).split())


def _events(data: bytes, origin: str) -> Iterator[Any]:
    import yaml  # about 15 ms (its pure-Python reader compiles large regular expressions): only when parsing

    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    try:
        for count, event in enumerate(yaml.parse(data, Loader=loader)):
            if count >= MAX_EVENTS:
                raise ParameterError(f"{origin}: more than {MAX_EVENTS} YAML nodes; a parameter file is far smaller")
            yield event
    except yaml.YAMLError as exc:
        raise ParameterError(f"{origin} is not valid YAML: {_yaml_error_text(exc, data)}") from None


class _Builder:
    """Build the document from libyaml events, iteratively (no recursion: depth is bounded, not the stack)."""

    def __init__(self, origin: str, allow_mappings: bool) -> None:
        self.origin = origin
        self.allow_mappings = allow_mappings

    def _fail(self, line: int, text: str) -> ParameterError:
        return ParameterError(f"{self.origin}, line {line}: {text}")

    def build(self, events: Iterator[Any]) -> Any:
        import yaml

        documents = 0
        root: Any = None
        have_root = False
        # frames: [kind, container, pending key, pending key line, first line]
        stack: list[list[Any]] = []
        for event in events:
            line = event.start_mark.line + 1
            if isinstance(event, yaml.DocumentStartEvent):
                documents += 1
                if documents > 1:
                    raise self._fail(line, "a second YAML document ('---'); rcl would merge it into the first: "
                                     "write one document")
                continue
            if isinstance(event, (yaml.StreamStartEvent, yaml.StreamEndEvent, yaml.DocumentEndEvent)):
                continue
            if isinstance(event, yaml.AliasEvent):
                raise self._fail(line, f"alias '*{event.anchor}': anchors and aliases are not supported "
                                 "(rcl refuses aliases)")
            anchor = getattr(event, "anchor", None)
            if anchor is not None:
                raise self._fail(line, f"anchor '&{anchor}': anchors and aliases are not supported "
                                 "(rcl refuses aliases)")
            tag = getattr(event, "tag", None)
            if tag is not None and not (isinstance(event, yaml.ScalarEvent) and tag == _STR_TAG):
                raise self._fail(line, f"tag '{tag}' is not supported (only !!str; rcl ignores every other tag)")
            top = stack[-1] if stack else None
            if top is not None and top[0] == "map" and top[2] is None and not isinstance(event, yaml.MappingEndEvent):
                # a key
                if not isinstance(event, yaml.ScalarEvent):
                    raise self._fail(line, "a key must be a plain name, not a sequence or a mapping")
                key = event.value
                if key == "":
                    raise self._fail(line, "empty key")
                if key in top[1]:
                    if len(stack) == 1 and self.allow_mappings:
                        raise self._fail(line, f"section {shown(key)} appears twice (first at line {top[1][key].line}); "
                                         "rcl would silently merge them: write one")
                    raise self._fail(line, f"duplicate key {shown(key)} (first at line {top[1][key].line}); rcl would "
                                     "silently keep the later value")
                top[2], top[3] = key, line
                continue
            if isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                frame = stack.pop()
                if frame[0] == "seq":
                    self._check_sequence(frame[1], frame[4])
                value = frame[1]
            elif isinstance(event, yaml.MappingStartEvent):
                if not self.allow_mappings or (top is not None and top[0] == "seq"):
                    raise self._fail(line, "a mapping is not allowed here (a parameter value is a scalar or a "
                                     "list of scalars)")
                if len(stack) >= MAX_DEPTH:
                    raise self._fail(line, f"nested deeper than {MAX_DEPTH} levels")
                stack.append(["map", {}, None, 0, line])
                continue
            elif isinstance(event, yaml.SequenceStartEvent):
                if top is not None and top[0] == "seq":
                    raise self._fail(line, "a list inside a list is not a parameter value")
                if top is None and self.allow_mappings:
                    raise self._fail(line, "the file must be a mapping of section names, not a list")
                stack.append(["seq", [], None, 0, line])
                continue
            elif isinstance(event, yaml.ScalarEvent):
                quoted = event.style in ("'", '"')
                if not quoted and event.value == "" and tag is None:
                    raise self._fail(line, "no value (rcl refuses an empty value)")
                value = scalar_value(event.value, quoted, tag)
            else:  # pragma: no cover - libyaml has no other event
                raise self._fail(line, f"unexpected YAML event {type(event).__name__}")
            # attach the finished value to its parent
            if not stack:
                root, have_root = value, True
            elif stack[-1][0] == "seq":
                stack[-1][1].append(value)
            else:
                parent = stack[-1]
                parent[1][parent[2]] = Entry(value, parent[3])
                parent[2] = None
        if not have_root:
            raise ParameterError(f"{self.origin} is empty")
        return root

    def _check_sequence(self, items: list[Any], line: int) -> None:
        if not items:
            raise self._fail(line, "an empty list (a node cannot declare a parameter of unknown type)")
        kinds = {type(item) for item in items}
        if len(kinds) > 1:
            names = sorted({"bool" if k is bool else "integer" if k is int else "double" if k is float else "string"
                            for k in kinds})
            raise self._fail(line, f"a list mixes {' and '.join(names)} items; rcl requires one type "
                             "(write 1.0, not 1, in a list of doubles)")


def read_bounded(path: str | Path, what: str = "parameter file") -> bytes:
    """The bytes of a regular file of at most :data:`MAX_FILE_BYTES` (a FIFO or a device is never opened)."""
    path = Path(path)
    try:
        info = os.stat(path)
    except OSError as exc:
        raise ParameterError(f"cannot read {what} '{path}': {exc.strerror or exc}") from None
    if stat.S_ISDIR(info.st_mode):
        raise ParameterError(f"cannot read {what} '{path}': it is a directory")
    if not stat.S_ISREG(info.st_mode):
        # reading a FIFO blocks until a writer comes, /dev/zero never ends: neither is a parameter file
        raise ParameterError(f"cannot read {what} '{path}': not a regular file")
    if info.st_size > MAX_FILE_BYTES:
        raise ParameterError(f"{what} '{path}' is {info.st_size} bytes; at most {MAX_FILE_BYTES} are allowed")
    try:
        with open(path, "rb") as handle:
            data = handle.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ParameterError(f"cannot read {what} '{path}': {exc.strerror or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ParameterError(f"{what} '{path}' is larger than {MAX_FILE_BYTES} bytes")
    return data


def _check_utf8(data: bytes, origin: str) -> None:
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise ParameterError(f"{origin} is not UTF-8 text: byte 0x{data[exc.start]:02x} at line {line} "
                             f"(byte {exc.start})") from None


def parse_document(data: bytes, origin: str) -> dict[str, Entry]:
    """The top-level mapping of a parameter file's bytes (``origin`` names it in errors)."""
    _check_utf8(data, origin)
    root = _Builder(origin, allow_mappings=True).build(_events(data, origin))
    if not isinstance(root, dict):
        raise ParameterError(f"{origin} must map section names ('/**' or a node name) to {{ros__parameters: {{...}}}}")
    return root


def read_document(path: str | Path) -> dict[str, Entry]:
    """Read and parse a parameter file (bounded size, rcl's value rules)."""
    return parse_document(read_bounded(path), f"parameter file '{path}'")


def parse_value_text(text: str, origin: str) -> Any:
    """A ``-p name:=value`` / ``--set name=value`` value: a scalar or a flat list, typed as rcl types it."""
    data = text.encode("utf-8", "surrogateescape")
    _check_utf8(data, origin)
    if text.strip() == "":
        raise ParameterError(f"{origin}: no value (rcl refuses an empty value)")
    return _Builder(origin, allow_mappings=False).build(_events(data, origin))


def flatten_entries(tree: dict[str, Entry], origin: str, prefix: str = "") -> dict[str, Entry]:
    """Nested mappings as dotted names; a dotted key that repeats a nested one is refused, naming both lines."""
    flat: dict[str, Entry] = {}
    pending = [(prefix, tree)]
    while pending:
        base, mapping = pending.pop()
        for key, entry in mapping.items():
            name = f"{base}{key}"
            if isinstance(entry.value, dict):
                if not entry.value:
                    raise ParameterError(f"{origin}, line {entry.line}: '{name}' is an empty mapping, not a value")
                pending.append((name + ".", entry.value))
                continue
            if name in flat:
                first, second = sorted((flat[name].line, entry.line))
                raise ParameterError(f"{origin}, line {second}: parameter '{name}' is set twice (also at line "
                                     f"{first}); rcl would silently keep one")
            flat[name] = entry
    return flat


def shown(value: Any, limit: int = 80) -> str:
    """``repr(value)``, cut to ``limit`` characters: an error line quotes what it refuses, never a megabyte of it."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 5] + "...'" + f" ({len(text)} characters)"


def ros_string(value: str) -> str:
    """``value`` as a YAML single-quoted scalar, so that a ``-p name:=...`` string stays a string for rcl.

    Unquoted, a path such as ``runs/a #1`` loses its end to a comment and ``1e3`` becomes a double.
    """
    if any(ord(ch) < 0x20 or ord(ch) == 0x7F for ch in value):
        raise ParameterError(f"{shown(value)} contains a control character; it cannot be passed to a ROS node")
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        raise ParameterError(f"{shown(value)} is not valid UTF-8; it cannot be passed to a ROS node") from None
    return "'" + value.replace("'", "''") + "'"
