"""A typed description of a YAML format: one tree serves the validator, the JSON Schema and the docs.

The nodes (``Number``, ``String``, ``Boolean``, ``Array``, ``ListOf``, ``Object``, ``Choice``)
check plain data (what YAML or JSON loading gives) and raise ``FieldError`` with the field path
(``target.spheres[1].radius``), the problem and, for data read by ``load_yaml``, the line. The
same nodes emit a JSON Schema (draft 2020-12) and reference-table rows, so the three cannot
drift apart. Frozen dataclasses whose fields are declared with ``param`` become ``Object``
nodes (``object_from_dataclass``) with their defaults, docs and bounds taken from the fields.

Nothing here knows about scenarios; vsplan.scenario describes the scenario format with it.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import numbers
import re
import sys
import typing
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import yaml

class _Missing:
    """Sentinel: no default (a required key)."""

    def __repr__(self) -> str:
        return "MISSING"


MISSING = _Missing()


class FieldError(ValueError):
    """A data error at a field path: str() is 'path: problem (line n)', one line."""

    def __init__(self, path: str, problem: str, line: int | None = None,
                 column: int | None = None):
        self.path, self.problem, self.line, self.column = path, problem, line, column
        super().__init__(self.__str__())

    def __str__(self) -> str:
        where = f"line {self.line}" + (f", column {self.column}" if self.column else "")
        if self.path:
            return f"{self.path}: {self.problem}" + (f" ({where})" if self.line else "")
        return f"{where}: {self.problem}" if self.line else self.problem


# --- YAML with line numbers --------------------------------------------------------------------

class LineDict(dict):
    """A mapping read from YAML: key_lines[key] = 1-based line of the key, dupes = repeated keys."""

    line: int | None = None

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.key_lines: dict = {}
        self.dupes: list[tuple[Any, int, int]] = []  # (key, line, line of the first occurrence)


class LineList(list):
    """A sequence read from YAML: item_lines[i] = 1-based line of item i."""

    line: int | None = None

    def __init__(self, *args):
        super().__init__(*args)
        self.item_lines: list[int] = []


MAX_YAML_DEPTH = 64  # nesting levels; a scenario needs 6 (docs/scenario.md, Limits)


class _Loader(yaml.SafeLoader):
    """SafeLoader that records line numbers and duplicate keys, reads 1e-3 as a float, and
    refuses nesting deeper than MAX_YAML_DEPTH (composing and constructing recurse once per
    level). _FastLoader does the same on libyaml (5x faster); its syntax errors say less, so
    a file it rejects is parsed again by _Loader for the message."""

    _depth = 0

    def compose_node(self, parent, index):
        if self._depth >= MAX_YAML_DEPTH:
            raise yaml.composer.ComposerError(
                None, None, f"nesting deeper than {MAX_YAML_DEPTH} levels (a documented limit)",
                self.peek_event().start_mark)
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


# YAML 1.1 (PyYAML) reads '1e-3' as a string (it wants '1.0e-3'); users write 1e-3.
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


@contextmanager
def _level(loader: _Loader, node):
    if loader._depth >= MAX_YAML_DEPTH:
        raise yaml.constructor.ConstructorError(
            None, None, f"nesting deeper than {MAX_YAML_DEPTH} levels (a documented limit)",
            node.start_mark)
    loader._depth += 1
    try:
        yield
    finally:
        loader._depth -= 1


def _construct_mapping(loader: _Loader, node: yaml.MappingNode) -> LineDict:
    with _level(loader, node):
        return _mapping(loader, node)


def _construct_sequence(loader: _Loader, node: yaml.SequenceNode) -> LineList:
    with _level(loader, node):
        out = LineList(loader.construct_object(child, deep=True) for child in node.value)
    out.line = node.start_mark.line + 1
    out.item_lines = [child.start_mark.line + 1 for child in node.value]
    return out


def _mapping(loader: _Loader, node: yaml.MappingNode) -> LineDict:
    # Keys given in this mapping, as opposed to those a merge key (<<: *anchor) brings in:
    # an explicit key overrides a merged one (YAML merge semantics); only two explicit ones clash.
    explicit = {id(k) for k, _ in node.value if k.tag != "tag:yaml.org,2002:merge"}
    loader.flatten_mapping(node)
    out = LineDict()
    out.line = node.start_mark.line + 1
    given: set = set()
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        line = key_node.start_mark.line + 1
        try:
            hash(key)
        except TypeError:
            raise yaml.constructor.ConstructorError(
                None, None, "a mapping key must be a plain value", key_node.start_mark
            ) from None
        if id(key_node) not in explicit:
            out.key_lines.setdefault(key, line)
        elif key in given:
            out.dupes.append((key, line, out.key_lines[key]))
        else:
            given.add(key)
            out.key_lines[key] = line
        out[key] = loader.construct_object(value_node, deep=True)
    return out


_Loader.add_constructor("tag:yaml.org,2002:map", _construct_mapping)
_Loader.add_constructor("tag:yaml.org,2002:seq", _construct_sequence)
_FastLoader = None
if getattr(yaml, "__with_libyaml__", False):
    class _FastLoader(yaml.CSafeLoader):
        """_Loader's resolver and constructors on libyaml's parser (which caps nesting itself)."""

        _depth = 0
        yaml_implicit_resolvers = _Loader.yaml_implicit_resolvers
        yaml_constructors = _Loader.yaml_constructors


def load_yaml(text: str):
    """Parse YAML text into LineDict/LineList/scalars; FieldError with the line on bad syntax."""
    for loader in (_FastLoader, _Loader) if _FastLoader is not None else (_Loader,):
        last = loader is _Loader
        try:
            return yaml.load(text, Loader=loader)  # noqa: S506 (a SafeLoader)
        except yaml.MarkedYAMLError as exc:
            if not last and "nesting" not in str(exc.problem):
                continue  # libyaml's syntax messages say less: parsed again for the message
            mark = exc.problem_mark or exc.context_mark
            problem = " ".join(p for p in (exc.context, exc.problem) if p) or "invalid YAML"
            if "nesting" in str(exc.problem):  # libyaml's own cap (1000) or ours
                problem = f"nesting deeper than {MAX_YAML_DEPTH} levels (a documented limit)"
            line, column = (mark.line + 1, mark.column + 1) if mark else (None, None)
            raise FieldError("", f"invalid YAML: {problem}", line, column) from None
        except yaml.YAMLError as exc:  # e.g. a reader error on non-printable characters
            if not last:
                continue
            raise FieldError("", f"invalid YAML: {str(exc).splitlines()[0]}") from None
        except RecursionError:  # nested !!set / !!omap, which bypass the constructors above
            raise FieldError("", f"invalid YAML: nesting deeper than {MAX_YAML_DEPTH} "
                             "levels") from None
        except ValueError:  # int() refuses more than sys.get_int_max_str_digits() digits
            raise FieldError("", f"invalid YAML: an integer with more than "
                             f"{sys.get_int_max_str_digits()} digits") from None


# --- formatting helpers ------------------------------------------------------------------------

def join(path: str, key) -> str:
    """Child path: join('a', 'b') = 'a.b', join('a', 3) = 'a[3]'; a key longer than 40
    characters or with a line break is shown quoted and cut (error messages are one line)."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    key = str(key)
    if len(key) > 40 or not key.isprintable():
        key = show(key)
    return f"{path}.{key}" if path else key


def show(value) -> str:
    """A short YAML-like rendering of a value for error messages."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, numbers.Integral):
        v = int(value)
        if abs(v) < 10**15:
            return str(v)
        exponent = math.log10(abs(v))  # exact enough for any size; str() of a 5000-digit int fails
        mantissa = 10 ** (exponent - math.floor(exponent))
        return f"{'-' if v < 0 else ''}{mantissa:.6g}e+{math.floor(exponent):02d}"
    if isinstance(value, numbers.Real):
        v = float(value)
        if math.isnan(v):
            return ".nan"
        if math.isinf(v):
            return ".inf" if v > 0 else "-.inf"
        return f"{v:.6g}"
    if isinstance(value, str):
        return repr(value if len(value) <= 40 else value[:37] + "...")
    if isinstance(value, (list, tuple)):
        inner = ", ".join(show(v) for v in value[:4])
        return f"[{inner}{', ...' if len(value) > 4 else ''}]"
    if isinstance(value, dict):
        return "{" + ", ".join(str(k) for k in list(value)[:4]) + "}"
    return repr(value)


def kind_of(value) -> str:
    """YAML name of a value's type: 'a string', 'a list', ..."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, numbers.Integral):
        return "an integer"
    if isinstance(value, numbers.Real):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)}"
    if isinstance(value, dict):
        return "a mapping"
    return type(value).__name__


def got(value) -> str:
    """'2012 (an integer)', or 'null': the value and its YAML type, for 'got ...' messages."""
    return "null" if value is None else f"{show(value)} ({kind_of(value)})"


def suggest(word, choices) -> str:
    """' (did you mean 'x'?)' for the closest choice (difflib), or ''."""
    if not isinstance(word, str) or len(word) > 100:
        return ""
    lower = {c.lower(): c for c in choices}
    if word.lower() in lower:
        return f" (did you mean {lower[word.lower()]!r}?)"
    close = difflib.get_close_matches(word.lower(), list(lower), n=1, cutoff=0.6)
    return f" (did you mean {lower[close[0]]!r}?)" if close else ""


def _line_of(data, key, default):
    if isinstance(data, LineDict):
        return data.key_lines.get(key, default)
    if isinstance(data, LineList) and isinstance(key, int) and key < len(data.item_lines):
        return data.item_lines[key]
    return default


# --- nodes -------------------------------------------------------------------------------------

class Ctx:
    """Walk state: records the line of every path seen, for errors raised after the walk."""

    def __init__(self):
        self.lines: dict[str, int] = {}

    def line_for(self, path: str) -> int | None:
        """Line of path or of its nearest recorded ancestor."""
        while path:
            if path in self.lines:
                return self.lines[path]
            cut = max(path.rfind("."), path.rfind("["))
            path = path[:cut] if cut > 0 else ""
        return None


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@dataclass(frozen=True)
class Number:
    """A finite real (or integer) number with optional bounds."""

    integer: bool = False
    minimum: float | None = None
    exclusive_minimum: float | None = None
    maximum: float | None = None

    def bounds(self) -> str:
        parts = []
        # "> 0" is implied by ">= 1e-09": only the binding lower bound is described
        if self.exclusive_minimum is not None and not (
                self.minimum is not None and self.minimum > self.exclusive_minimum):
            parts.append(f"> {show(self.exclusive_minimum)}")
        if self.minimum is not None:
            parts.append(f">= {show(self.minimum)}")
        if self.maximum is not None:
            parts.append(f"<= {show(self.maximum)}")
        return ", ".join(parts)

    def describe(self) -> str:
        return " ".join(p for p in ("integer" if self.integer else "number", self.bounds()) if p)

    def check(self, value, path: str, line, ctx: Ctx):
        if not _is_number(value):
            what = "an integer" if self.integer else "a number"
            raise FieldError(path, f"must be {what}, got {got(value)}", line)
        try:
            v = float(value)
        except OverflowError:
            raise FieldError(path, f"must be finite (|x| < 1.8e308), got {show(value)}",
                             line) from None
        if not math.isfinite(v):
            raise FieldError(path, f"must be finite, got {show(v)}", line)
        if self.integer:
            if not v.is_integer():
                raise FieldError(path, f"must be an integer, got {show(v)}", line)
            v = int(value)
        if self.exclusive_minimum is not None and not v > self.exclusive_minimum:
            raise FieldError(path, f"must be > {show(self.exclusive_minimum)}, got {show(v)}", line)
        if self.minimum is not None and not v >= self.minimum:
            raise FieldError(path, f"must be >= {show(self.minimum)}, got {show(v)}", line)
        if self.maximum is not None and not v <= self.maximum:
            raise FieldError(path, f"must be <= {show(self.maximum)}, got {show(v)}", line)
        return v

    def json(self) -> dict:
        out: dict = {"type": "integer" if self.integer else "number"}
        if self.minimum is not None:
            out["minimum"] = self.minimum
        if self.exclusive_minimum is not None:
            out["exclusiveMinimum"] = self.exclusive_minimum
        if self.maximum is not None:
            out["maximum"] = self.maximum
        return out


@dataclass(frozen=True)
class String:
    """A string, optionally one of a fixed set of choices."""

    choices: tuple[str, ...] = ()
    nonempty: bool = False
    one_line: bool = False  # no line break (names in one-line messages)

    def describe(self) -> str:
        if self.choices:
            return " \\| ".join(f"`{c}`" for c in self.choices)
        return "string"

    def check(self, value, path: str, line, ctx: Ctx):
        if not isinstance(value, str):
            hint = " (quote it)" if isinstance(value, (numbers.Number, bool)) else ""
            raise FieldError(path, f"must be a string, got {got(value)}{hint}", line)
        if self.choices and value not in self.choices:
            allowed = ", ".join(repr(c) for c in self.choices)
            raise FieldError(
                path, f"must be one of {allowed}, got {show(value)}{suggest(value, self.choices)}",
                line)
        if self.nonempty and not value.strip():
            raise FieldError(path, "must not be empty", line)
        if self.one_line and any(c in value for c in "\n\r\v\f\x85\u2028\u2029"):
            raise FieldError(path, f"must be one line (no line break), got {show(value)}", line)
        return value

    def json(self) -> dict:
        out: dict = {"type": "string"}
        if self.choices:
            out["enum"] = list(self.choices)
        if self.nonempty:
            out["minLength"] = 1
        if self.one_line:
            out["pattern"] = "^[^\\n\\r\\v\\f\\x85\\u2028\\u2029]*$"
        return out


@dataclass(frozen=True)
class Boolean:
    """true or false."""

    def describe(self) -> str:
        return "true \\| false"

    def check(self, value, path: str, line, ctx: Ctx):
        if not isinstance(value, bool):
            raise FieldError(path, f"must be true or false, got {got(value)}", line)
        return value

    def json(self) -> dict:
        return {"type": "boolean"}


@dataclass(frozen=True)
class Array:
    """A fixed-shape array of finite numbers as nested lists: shape (n,) or (rows, cols)."""

    shape: tuple[int, ...]
    element: Number = Number()

    def describe(self) -> str:
        el = "integers" if self.element.integer else "numbers"
        each = f", each {self.element.bounds()}" if self.element.bounds() else ""
        if len(self.shape) == 1:
            return f"[{self.shape[0]} {el}{each}]"
        return f"{self.shape[0]}x{self.shape[1]} matrix (list of rows) of {el}{each}"

    def _check(self, value, shape, path, line, ctx):
        n = shape[0]
        what = (
            f"a list of {n} {'numbers' if not self.element.integer else 'integers'}"
            if len(shape) == 1
            else f"a {shape[0]}x{shape[1]} matrix (a list of {shape[0]} rows of {shape[1]} numbers)"
        )
        if not isinstance(value, (list, tuple)):
            raise FieldError(path, f"must be {what}, got {got(value)}", line)
        if len(value) != n:
            count = f"{len(value)} {'items' if len(shape) == 1 else 'rows'}"
            raise FieldError(path, f"must be {what}, got {count}", line)
        out = []
        for i, item in enumerate(value):
            sub, sub_line = join(path, i), _line_of(value, i, line)
            if len(shape) == 1:
                out.append(self.element.check(item, sub, sub_line, ctx))
            else:
                out.append(self._check(item, shape[1:], sub, sub_line, ctx))
        return out

    def check(self, value, path: str, line, ctx: Ctx):
        return self._check(value, self.shape, path, line, ctx)

    def json(self) -> dict:
        out: dict = self.element.json()
        for n in reversed(self.shape):
            out = {"type": "array", "items": out, "minItems": n, "maxItems": n}
        return out


@dataclass(frozen=True)
class ListOf:
    """A list of items of one node type."""

    item: Any
    min_items: int = 0
    max_items: int | None = None

    def describe(self) -> str:
        return "list" + (f" (at most {self.max_items})" if self.max_items is not None else "")

    def check(self, value, path: str, line, ctx: Ctx):
        if not isinstance(value, (list, tuple)):
            hint = " (write [] for none)" if value is None else ""
            raise FieldError(path, f"must be a list, got {got(value)}{hint}", line)
        if len(value) < self.min_items:
            raise FieldError(path, f"must have at least {self.min_items} item(s), got {len(value)}", line)
        if self.max_items is not None and len(value) > self.max_items:
            raise FieldError(path, f"must have at most {self.max_items} items (a documented "
                             f"limit), got {len(value)}", line)
        out = []
        for i, item in enumerate(value):
            sub, sub_line = join(path, i), _line_of(value, i, line)
            ctx.lines.setdefault(sub, sub_line)
            out.append(self.item.check(item, sub, sub_line, ctx))
        return out

    def json(self) -> dict:
        out = {"type": "array", "items": self.item.json()}
        if self.min_items:
            out["minItems"] = self.min_items
        if self.max_items is not None:
            out["maxItems"] = self.max_items
        return out


@dataclass(frozen=True)
class Field:
    """One key of an Object: its node, a doc line, a default (MISSING = required) and a note
    shown instead of the default in the docs (e.g. 'same as camera.K')."""

    node: Any
    doc: str
    default: Any = MISSING
    required: bool = False
    default_note: str = ""


def _check_mapping(value, path, line):
    if not isinstance(value, dict):
        hint = " (omit the key to use the defaults)" if value is None else ""
        raise FieldError(path, f"must be a mapping, got {got(value)}{hint}", line)
    for key, dup_line, first in getattr(value, "dupes", ()):
        raise FieldError(join(path, str(key)), f"duplicate key (first given at line {first})", dup_line)


@dataclass(frozen=True, eq=False)
class Object:
    """A mapping with known keys (unknown keys are errors, with a did-you-mean suggestion).

    one_of: groups of keys of which exactly one must be given; at_most_one: at most one.
    """

    fields: dict
    doc: str = ""
    one_of: tuple[tuple[str, ...], ...] = ()
    at_most_one: tuple[tuple[str, ...], ...] = ()

    def describe(self) -> str:
        return "mapping"

    def check(self, value, path: str, line, ctx: Ctx):
        _check_mapping(value, path, line)
        for key in value:
            if key not in self.fields:
                allowed = ", ".join(self.fields)
                raise FieldError(
                    join(path, str(key)),
                    f"unknown key{suggest(key, self.fields)}; allowed here: {allowed}",
                    _line_of(value, key, line),
                )
        for group in self.one_of:
            given = [k for k in group if k in value]
            if len(given) != 1:
                names = " or ".join(repr(k) for k in group)
                problem = f"give exactly one of {names}" + (", not both" if given else "")
                raise FieldError(path, problem, line)
        for group in self.at_most_one:
            given = [k for k in group if k in value]
            if len(given) > 1:
                raise FieldError(path, f"give at most one of {' or '.join(map(repr, group))}", line)
        out = {}
        for key, f in self.fields.items():
            sub = join(path, key)
            if key not in value:
                if f.required:
                    raise FieldError(sub, "required key is missing", line)
                continue
            sub_line = _line_of(value, key, line)
            ctx.lines.setdefault(sub, sub_line)
            out[key] = f.node.check(value[key], sub, sub_line, ctx)
        return out

    def json(self) -> dict:
        props = {}
        for key, f in self.fields.items():
            s = dict(f.node.json())
            s["description"] = f.doc + (f" Default: {f.default_note}." if f.default_note else "")
            if f.default is not MISSING and not isinstance(f.node, Object):
                s["default"] = f.default
            props[key] = s
        out: dict = {"type": "object", "properties": props, "additionalProperties": False}
        if self.doc:
            out["description"] = self.doc
        required = [k for k, f in self.fields.items() if f.required]
        if required:
            out["required"] = required
        constraints = [
            {"oneOf": [{"required": [k]} for k in group]} for group in self.one_of
        ] + [{"not": {"required": list(group)}} for group in self.at_most_one]
        if constraints:
            out["allOf"] = constraints
        return out


@dataclass(frozen=True, eq=False)
class Choice:
    """A mapping with exactly one key naming the variant: {box: {...}} or {sphere: {...}}."""

    variants: dict
    doc: str = ""

    def describe(self) -> str:
        return "mapping with one key: " + " \\| ".join(f"`{k}`" for k in self.variants)

    def check(self, value, path: str, line, ctx: Ctx):
        _check_mapping(value, path, line)
        names = " or ".join(repr(k) for k in self.variants)
        for key in value:
            if key not in self.variants:
                raise FieldError(
                    join(path, str(key)),
                    f"unknown kind{suggest(key, self.variants)}; expected {names}",
                    _line_of(value, key, line),
                )
        if len(value) != 1:
            raise FieldError(path, f"must have exactly one key, {names}; got {len(value)}", line)
        (key, inner), = value.items()
        sub, sub_line = join(path, key), _line_of(value, key, line)
        ctx.lines.setdefault(sub, sub_line)
        return key, self.variants[key].check(inner, sub, sub_line, ctx)

    def json(self) -> dict:
        out = {
            "type": "object",
            "properties": {k: v.json() for k, v in self.variants.items()},
            "additionalProperties": False,
            "minProperties": 1,
            "maxProperties": 1,
        }
        if self.doc:
            out["description"] = self.doc
        return out


_HEX = re.compile(r"#[0-9a-fA-F]{6}")


@dataclass(frozen=True)
class Color:
    """An RGB colour: "#rrggbb" or [r, g, b] integers 0-255; checked value: [r, g, b] ints."""

    def describe(self) -> str:
        return "`\"#rrggbb\"` or [r, g, b] (0-255)"

    def check(self, value, path: str, line, ctx: Ctx):
        if isinstance(value, str):
            if not _HEX.fullmatch(value):
                raise FieldError(path, f"must be \"#rrggbb\" (6 hex digits), got {show(value)}",
                                 line)
            return [int(value[i:i + 2], 16) for i in (1, 3, 5)]
        return Array((3,), Number(integer=True, minimum=0, maximum=255)).check(value, path, line,
                                                                               ctx)

    def json(self) -> dict:
        return {"anyOf": [{"type": "string", "pattern": "^#[0-9a-fA-F]{6}$"},
                          Array((3,), Number(integer=True, minimum=0, maximum=255)).json()]}


@dataclass(frozen=True, eq=False)
class Either:
    """A value written either as a list (the ``short`` node) or as a mapping (``long``)."""

    short: Any
    long: Object

    def describe(self) -> str:
        return f"{self.short.describe()} or mapping"

    def check(self, value, path: str, line, ctx: Ctx):
        if isinstance(value, dict):
            return self.long.check(value, path, line, ctx)
        return self.short.check(value, path, line, ctx)

    def json(self) -> dict:
        return {"anyOf": [self.short.json(), self.long.json()]}


def check(node, data, path: str = "", ctx: Ctx | None = None):
    """Validate data against node; the plain checked value (lists, dicts, numbers)."""
    return node.check(data, path, getattr(data, "line", None), ctx or Ctx())


def json_schema(node, title: str = "", description: str = "") -> dict:
    """A JSON Schema (draft 2020-12) document for node."""
    out = {"$schema": "https://json-schema.org/draft/2020-12/schema"}
    if title:
        out["title"] = title
    body = node.json()
    if description:
        body["description"] = description
    out.update(body)
    return out


def reference_rows(node, path: str = "") -> list[tuple[str, str, str, str]]:
    """(key path, type, default, description) of every leaf key below node, in order."""
    rows = []
    if isinstance(node, Object):
        for key, f in node.fields.items():
            sub = join(path, key)
            is_list = isinstance(f.node, ListOf)
            kind = f"list of {f.node.item.describe()}" if is_list else f.node.describe()
            rows.append((sub, kind, _default_text(f), f.doc))
            if isinstance(f.node, (Object, Choice)):
                rows += reference_rows(f.node, sub)
            elif is_list and isinstance(f.node.item, (Object, Choice)):
                rows += reference_rows(f.node.item, sub + "[]")
            elif is_list and isinstance(f.node.item, Either):
                rows += reference_rows(f.node.item.long, sub + "[]")
    elif isinstance(node, Choice):
        for key, v in node.variants.items():
            sub = join(path, key)
            rows.append((sub, v.describe(), "", v.doc))
            rows += reference_rows(v, sub)
    return rows


def _default_text(f: Field) -> str:
    if f.default_note:
        return f.default_note
    if f.required:
        return "**required**"
    if f.default is MISSING or isinstance(f.node, Object):
        return ""
    return f"`{yaml_scalar(f.default)}`"


def _float_text(v: float) -> str:
    text = repr(float(v))
    mantissa, _, exponent = text.partition("e")
    if exponent and "." not in mantissa:  # YAML 1.1 readers need '1.0e-06', not '1e-06'
        text = f"{mantissa}.0e{exponent}"
    return text


_PLAIN = re.compile(r"[A-Za-z_][A-Za-z0-9_.-]*")
_RESERVED = {"true", "false", "yes", "no", "on", "off", "null", "y", "n", "~"}


def yaml_scalar(value) -> str:
    """A value in YAML flow style that reads back equal: true, 0.5, [1, 2], {a: 1}, "text"."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        if _PLAIN.fullmatch(value) and value.lower() not in _RESERVED:
            return value
        return json.dumps(value, ensure_ascii=False)  # a JSON string is a YAML double-quoted one
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return _float_text(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(yaml_scalar(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{yaml_scalar(k)}: {yaml_scalar(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"cannot write {type(value).__name__} as YAML")


def commented_yaml(node: Object, data: dict, indent: int = 0, comments: bool = True) -> list[str]:
    """Lines of block YAML for data (keys in the node's order), each key followed by
    '# its doc' when comments; leaves and list items in flow style."""
    pad, lines = " " * indent, []
    for key, f in node.fields.items():
        if key not in data:
            continue
        value = data[key]
        note = f"  # {f.doc}" if comments and f.doc else ""
        if isinstance(f.node, Object) and isinstance(value, dict):
            lines.append(f"{pad}{key}:{note}")
            lines += commented_yaml(f.node, value, indent + 2, comments)
        elif isinstance(f.node, ListOf) and isinstance(f.node.item, (Object, Choice)) and value:
            lines.append(f"{pad}{key}:{note}")
            lines += [f"{pad}  - {yaml_scalar(item)}" for item in value]
        else:
            lines.append(f"{pad}{key}: {yaml_scalar(value)}{note}")
    return lines


def markdown_table(rows) -> str:
    """Rows of reference_rows as a Markdown table."""
    lines = ["| key | type | default | meaning |", "| --- | --- | --- | --- |"]
    for key, kind, default, doc in rows:
        lines.append(f"| `{key}` | {kind} | {default} | {doc.replace('|', chr(92) + '|')} |")
    return "\n".join(lines) + "\n"


# --- dataclasses as Objects --------------------------------------------------------------------

def param(default, doc: str, *, choices: tuple[str, ...] = (), minimum=None,
          exclusive_minimum=None, maximum=None, key: tuple[str, str] | None = None):
    """A dataclass field with a default and the metadata object_from_dataclass needs.

    key: the YAML location (group, name) when it differs from the field name, e.g.
    ('degree', 'rotation') for degree_rotation.
    """
    meta = {"doc": doc, "choices": tuple(choices), "minimum": minimum,
            "exclusive_minimum": exclusive_minimum, "maximum": maximum, "key": key}
    return field(default=default, metadata=meta)


def _leaf_node(tp, meta) -> Any:
    if tp is bool:
        return Boolean()
    if tp is str:
        return String(choices=meta.get("choices", ()))
    if tp in (int, float):
        return Number(integer=tp is int, minimum=meta.get("minimum"),
                      exclusive_minimum=meta.get("exclusive_minimum"), maximum=meta.get("maximum"))
    raise TypeError(f"unsupported parameter type {tp!r}")


def object_from_dataclass(cls, doc: str = "") -> Object:
    """An Object node for a dataclass whose fields are declared with param() (or nested
    dataclasses of such fields); defaults and docs come from the dataclass itself."""
    hints = typing.get_type_hints(cls)
    fields_: dict = {}
    groups: dict[str, dict] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp, meta = hints[f.name], dict(f.metadata)
        if dataclasses.is_dataclass(tp):
            node: Any = object_from_dataclass(tp, meta.get("doc", ""))
        else:
            node = _leaf_node(tp, meta)
        default = MISSING if f.default is dataclasses.MISSING else f.default
        entry = Field(node, meta.get("doc", ""), default=default)
        if meta.get("key"):
            group, name = meta["key"]
            groups.setdefault(group, {})[name] = entry
            if group not in fields_:
                fields_[group] = None  # keep the position of the group
        else:
            fields_[f.name] = entry
    for group, members in groups.items():
        fields_[group] = Field(Object(members, f"{group} settings"), f"{group}: " + ", ".join(members))
    return Object(fields_, doc or (cls.__doc__ or "").strip().splitlines()[0])


def dataclass_from_data(cls, data: dict):
    """Build cls from data checked by object_from_dataclass(cls); absent keys keep defaults."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        key = f.metadata.get("key")
        if key:
            group, name = key
            if name in data.get(group, {}):
                kwargs[f.name] = data[group][name]
        elif f.name in data:
            tp = hints[f.name]
            value = data[f.name]
            kwargs[f.name] = dataclass_from_data(tp, value) if dataclasses.is_dataclass(tp) else value
    return cls(**kwargs)


def data_from_dataclass(obj) -> dict:
    """The plain mapping of a dataclass built by dataclass_from_data (every key written)."""
    out: dict = {}
    for f in dataclasses.fields(obj):
        if not f.init:
            continue
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            value = data_from_dataclass(value)
        elif isinstance(value, bool) or isinstance(value, str):
            pass
        elif isinstance(value, numbers.Integral):
            value = int(value)
        elif isinstance(value, numbers.Real):
            value = float(value)
        key = f.metadata.get("key")
        if key:
            out.setdefault(key[0], {})[key[1]] = value
        else:
            out[f.name] = value
    return out
