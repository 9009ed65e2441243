"""Snapshots of a component's object graph as plain data (the FMU state of the adapters).

:func:`snapshot` turns a value (typically a dict of an adapter's attributes, holding the pure
component model) into a tree of JSON types only: ``None``, ``bool``, ``int``, ``float``,
``str``, lists and dicts with string keys. :func:`restore` builds a new, independent object
graph from such a tree; :func:`to_bytes` / :func:`from_bytes` are its serialized form (UTF-8
JSON). Nothing is listed by hand: every attribute of every object is saved, so a state that a
component adds later cannot be forgotten; what cannot be saved is an error that names it.

What may appear in the graph (an allow-list):

* ``None``, ``bool``, ``int``, ``float`` (every value, ``-0.0``, ``inf`` and ``nan``
  included: JSON numbers are written with ``repr``, which round-trips exactly, and inf/nan as
  ``Infinity`` / ``NaN``), ``str``;
* ``list``, ``tuple``, ``dict`` (any keys of these types), ``set``, ``frozenset``,
  ``types.SimpleNamespace`` (the parameter objects);
* instances of classes defined in this package (the bundled ``components``: the plant model,
  the target and sensor, the controllers, their channels and networks), with their
  ``__dict__`` and ``__slots__``; the class is recorded by module and qualified name relative
  to the package and, on restore, must resolve to a class of the same package. Nothing else
  is ever imported or called: no pickle, no ``__reduce__``, no ``__init__``. A class may
  name caches it rebuilds on demand in ``STATE_DERIVED`` (the plant's closure of (1)-(2) for
  the last disturbances): they are saved as None, so the restored object rebuilds them.

Shared references and cycles are kept: a mutable container or an object seen again is
written as a reference to its first occurrence, so two parts of a model that share a list
still share it after :func:`restore`. Order is kept (dicts, object attributes).

Tree encoding (tags are single-key-sorted JSON objects; ``"i"`` is the id of a mutable node,
``{"r": id}`` a reference to it)::

    {"l": [...], "i": n}          list
    {"t": [...]}                   tuple
    {"d": [[k, v], ...], "i": n}   dict
    {"s": [...], "i": n}           set        {"fs": [...]} frozenset
    {"ns": [[name, v], ...], "i": n}          SimpleNamespace
    {"o": "module:Qual.Name", "a": [[name, v], ...], "i": n}   object of this package
    {"O": "package.module:Qual.Name", ...}   object of a further ``allowed`` package

Standard library only: this module is bundled into the FMUs.
"""

from __future__ import annotations

import importlib
import json
import math
from types import SimpleNamespace
from typing import Any, Dict, List, Sequence, Tuple

PACKAGE = __name__.rsplit(".", 1)[0]  # "components", or the FMU's bundled name
MAX_DEPTH = 200  # nesting of the tree (the models nest a few levels deep)

_SCALARS = (type(None), bool, int, float, str)


class StateError(ValueError):
    """A value cannot be saved, or a tree cannot be restored (names the path and the reason)."""


def _within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _class_name(cls: type, allowed: Sequence[str] = ()) -> Tuple[str, str]:
    """The tag and the recorded name of an allowed class.

    ``("o", "module:Qual")`` relative to :data:`PACKAGE`, ``("O", "package.module:Qual")`` for
    a class of one of the ``allowed`` packages.
    """
    module = cls.__module__
    if _within(module, PACKAGE):
        return "o", f"{module[len(PACKAGE):].lstrip('.')}:{cls.__qualname__}"
    if any(_within(module, p) for p in allowed):
        return "O", f"{module}:{cls.__qualname__}"
    raise StateError(f"class {module}.{cls.__qualname__} is not one of the "
                     f"{', '.join((PACKAGE,) + tuple(allowed))} package")


def _resolve(tag: str, name: Any, path: str, allowed: Sequence[str]) -> type:
    if not isinstance(name, str) or name.count(":") != 1:
        raise StateError(f"{path}: class name {name!r} is not 'module:Qualified.Name'")
    module, qual = name.split(":")
    if not all(part.isidentifier() for part in (module.split(".") if module else [])):
        raise StateError(f"{path}: module name {module!r} is not a dotted identifier")
    if not all(part.isidentifier() and not part.startswith("__") for part in qual.split(".")):
        raise StateError(f"{path}: class name {qual!r} is not a qualified identifier")
    if tag == "o":
        full = f"{PACKAGE}.{module}" if module else PACKAGE
    elif any(_within(module, p) for p in allowed):
        full = module
    else:
        raise StateError(f"{path}: module {module!r} is not in the allowed packages "
                         f"{', '.join((PACKAGE,) + tuple(allowed))}")
    try:
        obj: Any = importlib.import_module(full)
        for part in qual.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as exc:
        raise StateError(f"{path}: class {full}.{qual} not found ({exc})") from None
    if not isinstance(obj, type) or _class_name(obj, allowed) != (tag, name):
        raise StateError(f"{path}: {full}.{qual} is not a class of the allowed packages")
    return obj


def _attributes(obj: Any) -> List[Tuple[str, Any]]:
    """The instance attributes of ``obj``: its ``__slots__`` (set ones) then ``__dict__``.

    Attributes its class names in ``STATE_DERIVED`` (caches the object rebuilds on demand,
    such as a closure) are given as None.
    """
    derived = getattr(type(obj), "STATE_DERIVED", ())
    if derived:
        return [(name, None if name in derived else value)
                for name, value in _attributes_of(obj)]
    return _attributes_of(obj)


def _attributes_of(obj: Any) -> List[Tuple[str, Any]]:
    out: List[Tuple[str, Any]] = []
    seen = set()
    for cls in type(obj).__mro__:
        slots = cls.__dict__.get("__slots__", ())
        for name in (slots,) if isinstance(slots, str) else slots:
            if name in ("__dict__", "__weakref__") or name in seen:
                continue
            seen.add(name)
            try:
                out.append((name, object.__getattribute__(obj, name)))
            except AttributeError:  # an unset slot stays unset
                pass
    out.extend(getattr(obj, "__dict__", {}).items())
    return out


def snapshot(value: Any, allowed: Sequence[str] = ()) -> Any:
    """The plain-data tree of ``value`` (see the module notes).

    Parameters
    ----------
    value : object
        A value made of the allowed types.
    allowed : sequence of str
        Further packages whose classes may appear (e.g. ``("orchestrator.auv.kpis",)``; the
        master's observers), besides :data:`PACKAGE`.

    Returns
    -------
    object
        A tree of JSON types; :func:`restore` makes an equal, independent copy of ``value``.

    Raises
    ------
    StateError
        For a value of a type that is not allowed, named by its path (``x._model.p.seed``).
    """
    memo: Dict[int, int] = {}
    keep: List[Any] = []  # the originals stay alive while ids are compared

    def enc(v: Any, path: str, depth: int) -> Any:
        t = type(v)
        if t in _SCALARS:
            return v
        if depth > MAX_DEPTH:
            raise StateError(f"{path}: nested deeper than {MAX_DEPTH} levels")
        if t is tuple or (isinstance(v, tuple) and hasattr(t, "_fields")):  # a named tuple
            # (a component's named results) is saved and restored as the plain tuple it is
            return {"t": [enc(x, f"{path}[{j}]", depth + 1) for j, x in enumerate(v)]}
        if t is frozenset:
            return {"fs": [enc(x, f"{path}{{}}", depth + 1) for x in v]}
        ref = memo.get(id(v))
        if ref is not None:
            return {"r": ref}
        node_id = memo[id(v)] = len(memo)
        keep.append(v)
        if t is list:
            return {"l": [enc(x, f"{path}[{j}]", depth + 1) for j, x in enumerate(v)],
                    "i": node_id}
        if t is dict:
            return {"d": [[enc(k, f"{path} key", depth + 1), enc(x, f"{path}[{k!r}]", depth + 1)]
                          for k, x in v.items()], "i": node_id}
        if t is set:
            return {"s": [enc(x, f"{path}{{}}", depth + 1) for x in v], "i": node_id}
        if t is SimpleNamespace:
            return {"ns": [[k, enc(x, f"{path}.{k}", depth + 1)] for k, x in vars(v).items()],
                    "i": node_id}
        try:
            tag, name = _class_name(t, allowed)
        except StateError as exc:
            raise StateError(f"{path}: a {t.__module__}.{t.__qualname__} cannot be saved "
                             f"({exc}; allowed: plain data and classes of those)") from None
        return {tag: name, "a": [[k, enc(x, f"{path}.{k}", depth + 1)]
                                 for k, x in _attributes(v)], "i": node_id}

    return enc(value, "state", 0)


def restore(tree: Any, allowed: Sequence[str] = ()) -> Any:
    """A new object graph from a tree of :func:`snapshot` (see the module notes).

    ``allowed``: the further packages whose classes may be made (as for :func:`snapshot`).

    Raises
    ------
    StateError
        If the tree is malformed (an unknown tag, a reference before its node, a class that is
        not one of this package), named by its path; nothing is half-restored for the caller,
        who gets either the whole graph or the exception.
    """
    nodes: Dict[int, Any] = {}

    def register(node: Dict[str, Any], obj: Any, path: str) -> None:
        node_id = node.get("i")
        if type(node_id) is not int or node_id in nodes:
            raise StateError(f"{path}: missing or repeated node id {node_id!r}")
        nodes[node_id] = obj

    def pairs(items: Any, path: str) -> List[Any]:
        if type(items) is not list or not all(type(p) is list and len(p) == 2 for p in items):
            raise StateError(f"{path}: expected a list of [key, value] pairs")
        return items

    def items_of(node: Dict[str, Any], key: str, path: str) -> List[Any]:
        items = node[key]
        if type(items) is not list:
            raise StateError(f"{path}: {key!r} must hold a list")
        return items

    def dec(v: Any, path: str, depth: int) -> Any:
        t = type(v)
        if t in _SCALARS:
            return v
        if depth > MAX_DEPTH:
            raise StateError(f"{path}: nested deeper than {MAX_DEPTH} levels")
        if t is not dict or not v:
            raise StateError(f"{path}: a {t.__name__} is not a node of a state tree")
        keys = set(v)
        if keys == {"r"}:
            ref = v["r"]
            if type(ref) is not int or ref not in nodes:
                raise StateError(f"{path}: reference {ref!r} to no earlier node")
            return nodes[ref]
        if keys == {"t"}:
            return tuple(dec(x, f"{path}[{j}]", depth + 1)
                         for j, x in enumerate(items_of(v, "t", path)))
        if keys == {"fs"}:
            return frozenset(dec(x, f"{path}{{}}", depth + 1) for x in items_of(v, "fs", path))
        if keys == {"l", "i"}:
            out: Any = []
            register(v, out, path)
            out.extend(dec(x, f"{path}[{j}]", depth + 1)
                       for j, x in enumerate(items_of(v, "l", path)))
            return out
        if keys == {"d", "i"}:
            out = {}
            register(v, out, path)
            for k, x in pairs(v["d"], path):
                key = dec(k, f"{path} key", depth + 1)
                try:
                    out[key] = dec(x, f"{path}[{key!r}]", depth + 1)
                except TypeError:  # an unhashable key
                    raise StateError(f"{path}: key {key!r} is not hashable") from None
            return out
        if keys == {"s", "i"}:
            out = set()
            register(v, out, path)
            try:
                out.update(dec(x, f"{path}{{}}", depth + 1) for x in items_of(v, "s", path))
            except TypeError:
                raise StateError(f"{path}: a set member is not hashable") from None
            return out
        if keys == {"ns", "i"}:
            out = SimpleNamespace()
            register(v, out, path)
            for k, x in pairs(v["ns"], path):
                if type(k) is not str:
                    raise StateError(f"{path}: attribute name {k!r} is not a string")
                setattr(out, k, dec(x, f"{path}.{k}", depth + 1))
            return out
        if keys == {"o", "a", "i"} or keys == {"O", "a", "i"}:
            tag = "o" if "o" in keys else "O"
            cls = _resolve(tag, v[tag], path, allowed)
            try:
                out = object.__new__(cls)
            except TypeError as exc:
                raise StateError(f"{path}: cannot make a {v[tag]}: {exc}") from None
            register(v, out, path)
            for k, x in pairs(v["a"], path):
                if type(k) is not str or not k.isidentifier():
                    raise StateError(f"{path}: attribute name {k!r} is not an identifier")
                try:  # object.__setattr__: also frozen dataclasses
                    object.__setattr__(out, k, dec(x, f"{path}.{k}", depth + 1))
                except AttributeError as exc:
                    raise StateError(f"{path}.{k}: {exc}") from None
            return out
        raise StateError(f"{path}: unknown node with keys {sorted(keys)}")

    try:
        return dec(tree, "state", 0)
    except RecursionError:
        raise StateError(f"state: nested too deeply (more than {MAX_DEPTH} levels)") from None


def to_bytes(tree: Any) -> bytes:
    """UTF-8 JSON of a tree (floats by ``repr``: exact; ``NaN`` and ``Infinity`` included)."""
    return json.dumps(tree, separators=(",", ":"), allow_nan=True,
                      ensure_ascii=False).encode("utf-8")


def from_bytes(data: bytes) -> Any:
    """The tree of :func:`to_bytes`.

    Raises
    ------
    StateError
        If ``data`` is not UTF-8 JSON.
    """
    try:
        return json.loads(bytes(data).decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise StateError(f"the state is not UTF-8 JSON: {exc}") from None


def same(a: Any, b: Any) -> bool:
    """True if two trees are equal, floats compared bit for bit (``nan`` equals ``nan``).

    Useful in tests: ``snapshot(x) == snapshot(y)`` is False for a ``nan`` anywhere, and
    True for ``0.0`` against ``-0.0``.
    """
    if type(a) is not type(b):
        return False
    if type(a) is float:
        return (math.copysign(1.0, a) == math.copysign(1.0, b)
                and (a == b or (math.isnan(a) and math.isnan(b))))
    if type(a) is list:
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if type(a) is dict:
        return list(a) == list(b) and all(same(a[k], b[k]) for k in a)
    return a == b


# -- conformity: a restored tree must have the shape of the component's own -----------------
MAX_ITEMS = 1_000_000  # items of a sequence a class declares variable (STATE_VARIABLE)
_CONTAINERS = (list, tuple, dict, set, frozenset, SimpleNamespace)


def _plain_problem(value: Any, path: str, depth: int = 0) -> str:
    """Why ``value`` is not plain numbers and strings in lists and tuples, or ""."""
    t = type(value)
    if t in _SCALARS:
        return ""
    if depth > MAX_DEPTH:
        return f"{path}: nested deeper than {MAX_DEPTH} levels"
    if t in (list, tuple):
        if len(value) > MAX_ITEMS:
            return f"{path}: {len(value)} items, more than {MAX_ITEMS}"
        for j, item in enumerate(value):
            problem = _plain_problem(item, f"{path}[{j}]", depth + 1)
            if problem:
                return problem
        return ""
    return (f"{path} is a {t.__qualname__}, where this FMU holds no value yet (only numbers, "
            "strings, lists and tuples of them can be restored there)")


def _declared(obj: Any, what: str) -> frozenset:
    """The attribute names ``obj``'s class declares in ``what`` (``STATE_VARIABLE``, ...)."""
    return frozenset(getattr(type(obj), what, ()))


def _plain_type(v: Any) -> type:
    """``type(v)``, a named tuple counted as the tuple it is saved as (see :func:`snapshot`)."""
    t = type(v)
    return tuple if t is not tuple and isinstance(v, tuple) and hasattr(t, "_fields") else t


def shape_problem(template: Any, value: Any, path: str = "state",
                  variable: Sequence[str] = (), optional: Sequence[str] = ()) -> str:
    """Why ``value`` (a restored tree) does not have the shape of ``template``, or "".

    The schema is the template: an object graph of the component made by the component
    itself (its own build, its own state), never the payload. ``value`` conforms when:

    * an object is of the template's class, with the same attribute names (none added, such
      as one shadowing a method, none removed), each conforming;
    * a scalar is of the template's exact type: a ``float`` a float, an ``int`` (a count, an
      index) an ``int``, never a float (NaN) nor a bool, a ``bool`` a bool, a ``str`` a str;
    * a list, tuple, dict, set or namespace is of the template's type with the template's
      length and keys, item by item; an attribute its class names in ``STATE_VARIABLE``
      (a history, a queue) may hold any number of items (at most :data:`MAX_ITEMS`), each
      conforming to the template's first item, or plain data if the template is empty; a
      mapping declared so may hold any number of entries, keys of the template's first key's
      type (any number or string if it is empty), values as its first value;
    * ``None`` only where the template holds None, or for an attribute its class names in
      ``STATE_OPTIONAL``; where the template holds None (a value not yet computed) only plain
      data: numbers and strings in lists and tuples;
    * what the component makes of its parameters is what it makes of them: a namespace (the
      parameters a model keeps) and every attribute its class names in ``STATE_FIXED`` (the
      plant's mass terms, a network's centres, a channel's gains) equal the template's, bit
      for bit, so a state's model can never run on other parameters than the state's own
      ``_values``, which the adapter validates first.

    ``variable`` and ``optional`` apply these declarations to the top-level keys of a
    ``template`` that is a mapping (the adapter's attributes).

    Returns
    -------
    str
        The first difference, naming its path (``state['_model'].history[3][2]``).
    """
    seen: set = set()

    def check(tmpl: Any, val: Any, where: str, var: bool, opt: bool, depth: int) -> str:
        if tmpl is None:
            return _plain_problem(val, where, depth)
        if val is None:
            return "" if opt else f"{where} is None, where this FMU holds {_kind(tmpl)}"
        tt, tv = _plain_type(tmpl), _plain_type(val)
        if depth > MAX_DEPTH:
            return f"{where}: nested deeper than {MAX_DEPTH} levels"
        if tv is not tt:
            return f"{where} is {_kind(val)}, where this FMU holds {_kind(tmpl)}"
        if tt in _SCALARS:
            return ""
        key = (id(tmpl), id(val))
        if key in seen:  # a cycle or a shared node, checked once
            return ""
        seen.add(key)
        if tt in (list, tuple):
            if var:
                if len(val) > MAX_ITEMS:
                    return f"{where}: {len(val)} items, more than {MAX_ITEMS}"
                for j, item in enumerate(val):
                    problem = (check(tmpl[0], item, f"{where}[{j}]", False, False, depth + 1)
                               if tmpl else _plain_problem(item, f"{where}[{j}]", depth + 1))
                    if problem:
                        return problem
                return ""
            if len(val) != len(tmpl):
                return f"{where} has {len(val)} items, where this FMU holds {len(tmpl)}"
            for j, (a, b) in enumerate(zip(tmpl, val)):
                problem = check(a, b, f"{where}[{j}]", False, False, depth + 1)
                if problem:
                    return problem
            return ""
        if tt in (set, frozenset):
            kinds = {type(x) for x in tmpl}
            for x in val:
                if type(x) not in kinds and not (var and not tmpl and type(x) in _SCALARS):
                    return f"{where} holds {x!r}, {_kind(x)} this FMU does not hold there"
            if not var and len(val) != len(tmpl):
                return f"{where} has {len(val)} items, where this FMU holds {len(tmpl)}"
            return ""
        if tt is dict and var:  # a declared variable mapping (a sketch's bins): any keys
            if len(val) > MAX_ITEMS:
                return f"{where}: {len(val)} items, more than {MAX_ITEMS}"
            first = next(iter(tmpl.items()), None)
            for key, item in val.items():
                if type(key) not in _SCALARS or key is None:
                    return f"{where} has the key {key!r}, not a number or a string"
                if first is None:
                    problem = _plain_problem(item, f"{where}[{key!r}]", depth + 1)
                elif type(key) is not type(first[0]):
                    problem = (f"{where} has the key {key!r}, {_kind(key)}, where this FMU "
                               f"holds {_kind(first[0])}")
                else:
                    problem = check(first[1], item, f"{where}[{key!r}]", False, False,
                                    depth + 1)
                if problem:
                    return problem
            return ""
        if tt is dict or tt is SimpleNamespace or tt not in _CONTAINERS:
            if tt is dict:
                have, got = tmpl, val
            elif tt is SimpleNamespace:
                have, got = vars(tmpl), vars(val)
            else:
                have, got = dict(_attributes_of(tmpl)), dict(_attributes_of(val))
            if set(have) != set(got):
                extra = sorted(map(str, set(got) - set(have)))
                missing = sorted(map(str, set(have) - set(got)))
                return (f"{where} has " + "; ".join(
                    ([f"unknown attributes {extra}"] if extra else [])
                    + ([f"missing attributes {missing}"] if missing else [])))
            if depth == 0 and tt is dict:
                declared_var, declared_opt = frozenset(variable), frozenset(optional)
            elif tt in _CONTAINERS:
                declared_var = declared_opt = frozenset()
            else:
                declared_var = _declared(tmpl, "STATE_VARIABLE")
                declared_opt = _declared(tmpl, "STATE_OPTIONAL")
            if tt in _CONTAINERS:
                derived = fixed = frozenset()
            else:
                derived = _declared(tmpl, "STATE_DERIVED")
                fixed = _declared(tmpl, "STATE_FIXED")
            for name, a in have.items():
                if name in derived:  # a cache the object rebuilds: saved as None
                    problem = "" if got[name] is None else f"{where}.{name} is not None"
                elif name in fixed or tt is SimpleNamespace:  # made from the parameters
                    problem = ("" if _equal(a, got[name]) else
                               f"{where}.{name} is not what this FMU makes of the state's "
                               "parameters")
                else:
                    sub = (f"{where}[{name!r}]" if tt is dict else f"{where}.{name}")
                    problem = check(a, got[name], sub, name in declared_var,
                                    name in declared_opt, depth + 1)
                if problem:
                    return problem
            return ""
        return f"{where}: a {tt.__qualname__} cannot be compared"  # not reached (allow-list)

    return check(template, value, path, False, False, 0)


def _equal(a: Any, b: Any) -> bool:
    """True if two values have equal snapshots (floats bit for bit)."""
    try:
        return same(snapshot(a), snapshot(b))
    except StateError:
        return False


def _kind(value: Any) -> str:
    """A value's kind in messages, with its article: ``an int``, ``a float``, ``a list``..."""
    if value is None:
        return "None"
    t = type(value)
    name = t.__name__ if t in _SCALARS or t in _CONTAINERS else f"{t.__qualname__} object"
    return f"{'an' if name[0] in 'aeiouAEIOU' else 'a'} {name}"


def _is_object(value: Any) -> bool:
    t = type(value)
    return t not in _SCALARS and t not in _CONTAINERS


def carry(old: Any, new: Any) -> Any:
    """``new`` (a component rebuilt from changed parameters) with ``old``'s state carried over.

    What a component makes of its parameters comes from ``new``: its parameter namespaces,
    the attributes its class names in ``STATE_FIXED`` and the caches in ``STATE_DERIVED``;
    everything else (the state: numbers, lists of numbers, a history) from ``old``; objects
    of the same class, and lists of them, are merged attribute by attribute. A tunable
    parameter changed mid-run therefore acts from then on while the component goes on from
    where it was (issue #19, scenario events). ``new`` is changed in place and returned.
    """
    t = type(new)
    if type(old) is not t or t is SimpleNamespace:
        return new
    if t in (list, tuple):
        if len(old) == len(new) and any(_is_object(x) for x in new):
            return t(carry(a, b) for a, b in zip(old, new))
        return old
    if t is dict or t in (set, frozenset):
        return new if t is dict and set(old) != set(new) else old
    if t in _SCALARS:
        return old
    fixed = _declared(new, "STATE_FIXED") | _declared(new, "STATE_DERIVED")
    have = dict(_attributes_of(old))
    for name, value in _attributes_of(new):
        if name in fixed or type(value) is SimpleNamespace or name not in have:
            continue
        object.__setattr__(new, name, carry(have[name], value))
    return new
