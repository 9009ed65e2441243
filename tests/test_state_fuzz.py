"""The crafted-state tier (issue #18, S1/S2): an FMU state is data, never code.

Anyone can recompute a serialized state's CRC-32, so the shim's header proves nothing about
the payload. From a real state of each FMU (in the middle of a run, with its history and
pending samples), this tier crafts payloads with valid headers: attributes added (also ones
shadowing methods: ``do_step``, ``evaluate``), removed, retyped (None, bool, int, NaN where a
count belongs, str, containers), resized (an item added, removed, doubled), objects swapped
for other allowed classes or namespaces, deep nesting, huge sequences, malformed trees
(references to no node, unknown tags, classes outside the package, unhashable keys) and bad
envelopes. Each is deserialized and set through fmpy (the binary with the status shim), read
back and stepped.

Every payload must end in one of two ways, and the tier counts both:

* fmi2Error, with the instance exactly as before (its serialized state byte for byte);
* fmi2OK, with the state read back equal to the payload (an exact restore: what was set is
  what the payload says, floats bit for bit).

Never a crash (the child process ends normally; a crash names its payload), never a state
accepted but altered. Afterwards the instance still runs exactly as from the good state.
The acceptance: at least 1,000 payloads over the seven FMUs. A sample also goes through the C
host (tests/c_host/fmu_host.c), where no Python host is around to catch anything.
"""

from __future__ import annotations

import copy
import json
import math
import os
import random
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Dict, Iterator, List, Tuple

import pytest
from helpers import run_c_host, signal_text, state_payload, with_payload

from components import state as st

pytestmark = pytest.mark.fmu

ROOT = Path(__file__).resolve().parent.parent
CHILD = Path(__file__).with_name("fmu_state_child.py")
K_SAVE = 60  # the good state: 0.6 s into a run with moving inputs (fmu_state_child.inputs_at)
PER_FMU = 200  # crafted payloads per FMU case (seven cases: 1,400 in all)

CASES: Dict[str, Tuple[str, Dict[str, Any]]] = {
    "AuvPlant": ("AuvPlant", {"T_act": 0.2, "tau_u_max": 100.0}),
    "TargetSensor": ("TargetSensor", {"sigma_delta": 0.1, "p_dropout": 0.2, "T_s": 0.05,
                                      "latency": 0.12, "measure_chi": False}),
    "TargetEstimator": ("TargetEstimator", {"latency": 0.05, "history": 0.1}),
    "AntsmcController": ("AntsmcController", {"mode": 1}),
    "PidController": ("PidController", {}),
    "SmcController": ("SmcController", {}),
    "OceanCurrent": ("OceanCurrent", {"model": 1, "sigma_V": 0.1, "T_V": 2.0, "sigma_psi": 0.2,
                                      "seed": 4}),
}
METHOD_NAMES = ("do_step", "evaluate", "advance", "step", "build", "outputs", "sample",
                "get_real", "_outputs", "log", "__class__", "__dict__")


def run_child(built_fmus: Dict[str, Path], tmp: Path, ident: str, params: Dict[str, Any],
              blobs: List[bytes]) -> Dict[str, Any]:
    out, progress, spec = tmp / "out.json", tmp / "progress", tmp / "job.json"
    for p in (out, progress):
        p.unlink(missing_ok=True)
    spec.write_text(json.dumps({
        "fmus": {k: str(v) for k, v in built_fmus.items()}, "ident": ident, "params": params,
        "task": "crafted", "k_save": K_SAVE, "blobs": [b.hex() for b in blobs],
        "progress": str(progress), "out": str(out)}))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])))
    proc = subprocess.run([sys.executable, str(CHILD), str(spec)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    if proc.returncode != 0 or not out.exists():
        at = progress.read_text() if progress.exists() else "?"
        pytest.fail(f"{ident}: the host {signal_text(proc.returncode)} at crafted payload "
                    f"{at}:\n{proc.stderr[-2000:]}")
    return json.loads(out.read_text())


# -- crafting -----------------------------------------------------------------------------
def _locations(root: Any) -> List[Tuple[Any, Any]]:
    """(container, key) of every value in the restored graph (objects, dicts, lists,
    namespaces; of a long list its first and last items), each container once."""
    found: List[Tuple[Any, Any]] = []
    seen = set()

    def walk(node: Any, depth: int) -> None:
        if id(node) in seen or depth > 12:
            return
        if isinstance(node, (dict, list)) or hasattr(node, "__dict__"):
            seen.add(id(node))
        if isinstance(node, dict):
            items = list(node.items())
        elif isinstance(node, list):
            items = list(enumerate(node))
            items = items[:1] + items[-1:] if len(items) > 2 else items
        elif isinstance(node, tuple):
            for x in node[:1] + node[-1:]:
                walk(x, depth + 1)
            return
        elif type(node).__module__.startswith("components") or isinstance(node,
                                                                         SimpleNamespace):
            items = st._attributes_of(node)
        else:
            return
        for key, value in items:
            found.append((node, key))
            walk(value, depth + 1)

    walk(root, 0)
    return found


def _get(container: Any, key: Any) -> Any:
    return container[key] if isinstance(container, (dict, list)) else getattr(container, key)


def _put(container: Any, key: Any, value: Any) -> None:
    if isinstance(container, (dict, list)):
        container[key] = value
    else:
        object.__setattr__(container, key, value)


def _replacements(value: Any, rng: random.Random) -> List[Any]:
    """Values of another type or shape than ``value``."""
    out: List[Any] = [None, True, 0, 7, -1, 10 ** 40, 2.5, math.nan, math.inf, "x", "",
                      [], [1.0], (0.0,), {"k": 1.0}, SimpleNamespace(a=1.0)]
    if isinstance(value, (list, tuple)) and value:
        t = type(value)
        out += [t(list(value) + [copy.deepcopy(value[-1])]), t(list(value)[:-1]),
                t(list(value) * 2), t([None] * len(value)),
                t([math.nan if isinstance(x, int) else x for x in value])]
    if isinstance(value, int) and not isinstance(value, bool):
        out += [float(value), math.nan, 2 ** 63, -(2 ** 70)]
    if isinstance(value, float):
        out += [int(value) if math.isfinite(value) else 0, -value, str(value)]
    rng.shuffle(out)
    return out


def graph_payloads(tree: Dict[str, Any], rng: random.Random) -> Iterator[Tuple[bytes, bool]]:
    """Payloads whose attribute graph is tampered, each a valid state tree re-encoded, with
    whether it must be refused: an attribute added or removed, an object's class swapped, a
    parameter a model keeps changed. A value changed in kind or size elsewhere may be data
    the FMU accepts (a slot with no value yet holds plain data; a history grows); then the
    restore must be exact."""
    attributes = st.restore(tree["attributes"])
    locations = _locations(attributes)
    rng.shuffle(locations)

    def encoded(attrs: Any) -> bytes:
        return st.to_bytes(dict(tree, attributes=st.snapshot(attrs)))

    for container, key in locations:
        if not isinstance(container, list) and rng.random() < 0.3:  # add or remove
            attrs = copy.deepcopy(attributes)
            twin = _find(attrs, attributes, container)
            if isinstance(twin, dict):
                twin[rng.choice(METHOD_NAMES)] = 1
            elif not hasattr(twin, "__dict__"):  # __slots__ only: nothing can be added
                continue
            elif rng.random() < 0.5:
                twin.__dict__[rng.choice(METHOD_NAMES)] = rng.choice([1, None, "x"])
            elif key in getattr(twin, "__dict__", {}):
                del twin.__dict__[key]
            else:
                continue
            yield encoded(attrs), True
        value = _get(container, key)
        for new in _replacements(value, rng)[:3]:
            attrs = copy.deepcopy(attributes)
            _put(_find(attrs, attributes, container), key, new)
            try:
                payload = encoded(attrs)
            except st.StateError:  # a value snapshot itself refuses: not a payload
                continue
            changed = not st.same(st.snapshot(new), st.snapshot(value))
            yield payload, isinstance(container, SimpleNamespace) and changed
        if type(value).__module__.startswith("components"):  # an object: swap its class
            attrs = copy.deepcopy(attributes)
            _put(_find(attrs, attributes, container), key,
                 SimpleNamespace(**dict(st._attributes_of(value))))
            yield encoded(attrs), True


def adapter_payloads(tree: Dict[str, Any]) -> Iterator[bytes]:
    """The adapter's own attributes retyped or resized: each must be refused."""
    attributes = st.restore(tree["attributes"])
    for key, value in (("steps", math.nan), ("steps", True), ("steps", 1.5), ("steps", None),
                       ("time", None), ("time", "soon"), ("time", 1), ("t0", [0.0]),
                       ("_initialized", 1), ("_failure", None), ("_values", None),
                       ("_values", {}), ("_explicit", ["no such parameter"]),
                       ("_inputs", attributes["_inputs"] + [0.0]),
                       ("_inputs", attributes["_inputs"][:-1]),
                       ("_cache", tuple(attributes["_cache"]) + (0.0,)),
                       ("_cache", list(attributes["_cache"]))):
        attrs = copy.deepcopy(attributes)
        attrs[key] = value
        yield st.to_bytes(dict(tree, attributes=st.snapshot(attrs)))
    for name, value in attributes["_values"].items():  # each parameter retyped
        attrs = copy.deepcopy(attributes)
        attrs["_values"][name] = {bool: 1, int: 1.0, float: "1", str: 1.0}[type(value)]
        yield st.to_bytes(dict(tree, attributes=st.snapshot(attrs)))


def _find(copied: Any, original: Any, target: Any) -> Any:
    """The node of ``copied`` (a deep copy of ``original``) at ``target``'s position."""
    if original is target:
        return copied
    stack = [(copied, original)]
    seen = set()
    while stack:
        c, o = stack.pop()
        if id(o) in seen:
            continue
        seen.add(id(o))
        if o is target:
            return c
        if isinstance(o, dict):
            stack += [(c[k], o[k]) for k in o]
        elif isinstance(o, (list, tuple)):
            stack += list(zip(c, o))
        elif type(o).__module__.startswith("components") or isinstance(o, SimpleNamespace):
            mine = dict(st._attributes_of(c))
            stack += [(mine[k], v) for k, v in st._attributes_of(o)]
    raise LookupError("target not found")


def _nested(depth: int, start_id: int) -> Any:
    node: Any = 1.0
    for j in range(depth):
        node = {"l": [node], "i": start_id + j}
    return node


def tree_payloads(tree: Dict[str, Any]) -> Iterator[bytes]:
    """Malformed trees and envelopes (JSON level)."""
    attrs = tree["attributes"]
    first = attrs["d"][0]  # [key, value] of the adapter's first attribute

    def with_first(value: Any) -> bytes:
        t = copy.deepcopy(tree)
        t["attributes"]["d"][0] = [first[0], value]
        return st.to_bytes(t)

    for bad in ({"r": 10 ** 6}, {"r": "0"}, {"x": 1}, {}, [], {"l": 1, "i": 0},
                {"o": "os:system", "a": [], "i": 10 ** 6},
                {"O": "os:system", "a": [], "i": 10 ** 6},
                {"o": "state:StateError", "a": [], "i": 10 ** 6},
                {"o": "..:X", "a": [], "i": 10 ** 6}, {"o": "plant:PlantModel.__init__",
                                                       "a": [], "i": 10 ** 6},
                {"o": "plant:PlantModel", "a": [["__class__", 1]], "i": 10 ** 6},
                {"o": "plant:PlantModel", "a": [["not an identifier", 1]], "i": 10 ** 6},
                {"d": [[{"l": [], "i": 10 ** 6}, 1]], "i": 10 ** 6 + 1},
                {"s": [{"l": [], "i": 10 ** 6}], "i": 10 ** 6 + 1},
                {"ns": [[1, 2]], "i": 10 ** 6}, {"t": {"a": 1}},
                {"l": [], "i": 0},  # a repeated node id
                _nested(150, 10 ** 6), _nested(260, 10 ** 6),
                {"l": [0.0] * 200_000, "i": 10 ** 6}):
        yield with_first(bad)
    for key, value in (("format", "pickle"), ("version", 2), ("version", 1.0),
                       ("fmu", "AuvPlant2"), ("package", "os"), ("attributes", []),
                       ("attributes", None), ("attributes", {"d": [], "i": 0})):
        yield st.to_bytes(dict(tree, **{key: value}))
    text = st.to_bytes(tree)
    yield text[:-1]
    yield b"[" * 100_000 + b"]" * 100_000
    yield b'{"format": 1' + b"9" * 5000 + b"}"
    yield text.replace(b'"attributes"', b'"attributes", "attributes"', 1)


def crafted(blob: bytes, seed: int, n: int) -> Tuple[List[bytes], List[bool]]:
    """``n`` crafted blobs (valid headers) from the good state ``blob``, and for each whether
    it must be refused."""
    tree = json.loads(state_payload(blob))
    rng = random.Random(seed)
    labelled = [(p, True) for p in tree_payloads(tree)]
    labelled += [(p, True) for p in adapter_payloads(tree)][:60]
    graph = list(graph_payloads(tree, rng))
    rng.shuffle(graph)
    labelled += graph[:max(0, n - len(labelled))]
    return [with_payload(blob, p) for p, _ in labelled], [m for _, m in labelled]


def normalized(payload: bytes) -> Any:
    """The payload's attributes as restored and snapshot again (node ids renumbered)."""
    return st.snapshot(st.restore(json.loads(payload)["attributes"]))


# -- the tier -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tier(built_fmus, tmp_path_factory) -> Dict[str, Dict[str, Any]]:
    results = {}
    for j, (case, (ident, params)) in enumerate(CASES.items()):
        tmp = tmp_path_factory.mktemp(f"crafted_{case}")
        good = bytes.fromhex(run_child(built_fmus, tmp, ident, params, [])["before"])
        blobs, must = crafted(good, 1000 + j, PER_FMU)
        results[case] = {"good": good, "blobs": blobs, "must_refuse": must,
                         **run_child(built_fmus, tmp, ident, params, blobs)}
    return results


def test_crafted_states_are_refused_whole_or_restored_exactly(tier):
    total = refused = accepted = must = 0
    for case, r in tier.items():
        good = r["before"]
        assert bytes.fromhex(good) == r["good"]
        assert len(r["records"]) == len(r["blobs"]) >= PER_FMU
        for j, (blob, rec, must_refuse) in enumerate(zip(r["blobs"], r["records"],
                                                         r["must_refuse"])):
            total += 1
            must += must_refuse
            what = f"{case} payload {j}: {state_payload(blob)[:300]!r} -> {rec}"
            status = rec["set"] if rec["status"] == 0 else rec["status"]
            assert status in (0, 3), what  # fmi2OK or fmi2Error, nothing else
            if status == 3:
                refused += 1
                assert rec["after"] == good, what  # a refused state changed nothing
                assert rec["messages"], what  # and said why
            else:
                accepted += 1
                assert not must_refuse, what  # added, removed, swapped, retyped: refused
                after = state_payload(bytes.fromhex(rec["after"]))
                assert st.same(normalized(after), normalized(state_payload(blob))), what
            assert rec["step"] in (0, 3), what  # the next step: done or refused, no crash
        assert r["after_all"] == r["reference"], case  # the instance still runs as before
    assert total >= 1000 and must >= 500 and accepted, (total, must, refused, accepted)


def test_the_refusals_name_what_is_wrong(tier):
    """A sample of the reasons: the path of the attribute and what it should be."""
    messages = [m for r in tier.values() for rec in r["records"] for m in rec["messages"]]
    joined = "\n".join(messages)
    for text in ("unknown attributes", "missing attributes", "where this FMU holds an int",
                 "items, where this FMU holds", "is None, where this FMU holds",
                 "reference", "not UTF-8 JSON", "nested", "the state is unchanged"):
        assert text in joined, text


def test_a_sample_through_the_c_host(tier, c_host, built_fmus, tmp_path):
    """Forty crafted payloads per FMU through the C host: each call returns a status."""
    from fmpy import extract, read_model_description

    for case, r in tier.items():
        ident = CASES[case][0]
        fmu = built_fmus[ident]
        md = read_model_description(str(fmu))
        folder = Path(extract(str(fmu), unzipdir=str(tmp_path / case)))
        calls = ["instantiate", "setup 0", "enter", "exit", "step 0 0.01"]
        picks = r["blobs"][:40]
        for j, blob in enumerate(picks):
            path = tmp_path / f"{case}_{j}.bin"
            path.write_bytes(blob)
            calls += [f"deserialize_file {path}", "setstate", "step 0.01 0.01"]
        calls += ["terminate", "free"]
        binary = folder / "binaries" / "linux64" / f"{ident}.so"
        run = run_c_host(c_host, binary, (folder / "resources").as_uri(), md.guid, "c", calls,
                         tmp_path, timeout=300)  # ends normally (no crash): its "end" line
        lines = [ln for ln in run.lines if " -> " in ln]
        sets = [ln for ln in lines if ln.startswith("setstate")]
        assert len(sets) == len(picks), "\n".join(run.lines[-20:])
        assert all(ln.split(" -> ")[1].split()[0] in ("OK", "Error") for ln in sets), sets
        assert lines[-1].startswith("free"), lines[-3:]
