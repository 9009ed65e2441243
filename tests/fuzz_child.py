"""Child process of the fuzz tier (tests/test_fuzz.py): runs a batch of FMI call sequences.

``python tests/fuzz_child.py FMUS_JSON CASES_FILE WORK_DIR`` -- ``FMUS_JSON`` maps a model
identifier to its ``.fmu``; ``CASES_FILE`` is a JSON list of cases; the FMUs are extracted into
``WORK_DIR``. A case is
``{"instances": [{"fmu": ident, "name": name}, ...], "ops": [[k, op, *args], ...]}``: the
instances are created first (fmpy's ``FMU2Slave``, logging on), then each op is called on
instance ``k`` through fmpy's low-level ``fmi2...`` functions (so that the status is exact and
the values of a failed getter are still read), then every instance is freed. Ops::

    ["setup", t0]  ["enter"]  ["exit"]  ["step", t, h]  ["terminate"]  ["reset"]
    ["get", type, vrs]  ["set", type, vrs, values]  ["realstatus", kind]  ["boolstatus", kind]

``type`` is Real, Integer, Boolean or String; a String value ``["bytes", hex]`` is passed as
raw bytes (not UTF-8). Output: JSON lines, each flushed before the next call, so that what was
started survives a crash of this process: ``{"start": i}`` before case ``i``, ``{"op": j}``
before its op ``j`` (``-1``: instantiation, ``-2``: freeing), ``{"case": i, "calls": [...]}``
after it and ``{"end": n}`` at the end (then the process exits normally, with status 0). A call
record is ``{"k", "op", "status" (int, "NULL" for a failed fmi2Instantiate, "skip" on a missing
instance), "value", "msgs": [[instance, status, category, text], ...], "stray": [...]}``;
``stray`` holds the messages that other instances' loggers received during the call (there
should be none).
"""

from __future__ import annotations

import ctypes
import gc
import json
import sys
import tempfile
from typing import Any, Dict, List

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException, calloc, free
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2Boolean,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Integer,
    fmi2Real,
    fmi2String,
    fmi2ValueReference,
)

SINKS: Dict[int, List[list]] = {}


def _route(env: Any, instance: bytes, status: int, category: bytes, message: bytes) -> None:
    sink = SINKS.get(int(env or 0))
    if sink is not None:
        sink.append([(instance or b"").decode("utf-8", "surrogateescape"), status,
                     (category or b"").decode("utf-8", "surrogateescape"),
                     (message or b"").decode("utf-8", "surrogateescape")])


LOGGER = fmi2CallbackLoggerTYPE(_route)
ALLOC = fmi2CallbackAllocateMemoryTYPE(calloc)
FREE = fmi2CallbackFreeMemoryTYPE(free)


def callbacks(env: int) -> Any:
    cb = fmi2CallbackFunctions()
    cb.logger, cb.allocateMemory, cb.freeMemory = LOGGER, ALLOC, FREE
    cb.componentEnvironment = env
    try:  # fmpy's proxy formats the variadic message
        from fmpy.logging import addLoggerProxy
        addLoggerProxy(ctypes.byref(cb))
    except Exception:  # noqa: BLE001 - the plain callback still works
        pass
    return cb


def emit(record: dict) -> None:
    sys.stdout.write(json.dumps(record) + "\n")
    sys.stdout.flush()


CTYPES = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean, "String": fmi2String}


def _encode(value: Any) -> Any:
    if isinstance(value, list) and value[:1] == ["bytes"]:
        return bytes.fromhex(value[1])
    return value.encode("utf-8")


def call(fmu: FMU2Slave, op: str, args: list) -> tuple:
    """Run one op on ``fmu``; (status, value)."""
    c = fmu.component
    value: Any = None
    out: Any = None
    try:
        if op == "setup":
            status = fmu.fmi2SetupExperiment(c, 0, 0.0, args[0], 0, 0.0)
        elif op == "enter":
            status = fmu.fmi2EnterInitializationMode(c)
        elif op == "exit":
            status = fmu.fmi2ExitInitializationMode(c)
        elif op == "step":
            status = fmu.fmi2DoStep(c, args[0], args[1], 1)
        elif op == "terminate":
            status = fmu.fmi2Terminate(c)
        elif op == "reset":
            status = fmu.fmi2Reset(c)
        elif op in ("realstatus", "boolstatus"):
            out = fmi2Real(float("nan")) if op == "realstatus" else fmi2Boolean(-7)
            fn = fmu.fmi2GetRealStatus if op == "realstatus" else fmu.fmi2GetBooleanStatus
            status = fn(c, args[0], ctypes.byref(out))
        elif op in ("get", "set"):
            kind, vrs = args[0], args[1]
            n = len(vrs)
            vr = (fmi2ValueReference * n)(*vrs)
            if op == "get":
                out = (CTYPES[kind] * n)()
                if kind == "Real":
                    for i in range(n):
                        out[i] = -12345.0  # a value the FMU must overwrite
                status = getattr(fmu, f"fmi2Get{kind}")(c, vr, n, out)
            else:
                values = args[2]
                if kind == "String":
                    values = [_encode(v) for v in values]
                arr = (CTYPES[kind] * n)(*values)
                status = getattr(fmu, f"fmi2Set{kind}")(c, vr, n, arr)
        else:
            raise ValueError(f"unknown op {op!r}")
    except FMICallException as exc:
        status = exc.status
    if out is not None:
        if isinstance(out, ctypes.Array):
            value = [x.decode("utf-8", "surrogateescape") if isinstance(x, bytes) else x
                     for x in out]
        else:
            value = out.value
    return status, value


def run_case(case: dict, fmus: Dict[str, str], dirs: Dict[str, str],
             mds: Dict[str, Any], env0: int) -> List[dict]:
    records: List[dict] = []
    slaves: List[Any] = []
    envs: List[int] = []
    for k, inst in enumerate(case["instances"]):
        emit({"op": -1, "k": k})
        ident = inst["fmu"]
        env = env0 + k
        sink: List[list] = []
        SINKS[env] = sink
        envs.append(env)
        fmu = FMU2Slave(guid=mds[ident].guid, unzipDirectory=dirs[ident],
                        modelIdentifier=ident, instanceName=inst["name"])
        try:
            fmu.instantiate(loggingOn=True, callbacks=callbacks(env))
            status = 0
        except Exception:  # noqa: BLE001 - fmpy: "Failed to instantiate model"
            fmu.freeLibrary()
            fmu, status = None, "NULL"
        slaves.append(fmu)
        records.append({"k": k, "op": "instantiate", "status": status, "value": None,
                        "msgs": list(sink), "stray": []})
        sink.clear()
    for j, (k, op, *args) in enumerate(case["ops"]):
        emit({"op": j, "k": k})
        fmu = slaves[k]
        if fmu is None:
            records.append({"k": k, "op": op, "status": "skip", "value": None, "msgs": [],
                            "stray": []})
            continue
        for env in envs:
            SINKS[env].clear()
        status, value = call(fmu, op, args)
        stray = [m for e in envs if e != envs[k] for m in SINKS[e]]
        records.append({"k": k, "op": op, "status": status, "value": value,
                        "msgs": list(SINKS[envs[k]]), "stray": stray})
    emit({"op": -2})
    for fmu in slaves:
        if fmu is not None:
            fmu.freeInstance()
    gc.collect()
    for env in envs:
        SINKS.pop(env, None)
    return records


def main() -> None:
    fmus = json.loads(sys.argv[1])
    with open(sys.argv[2], encoding="utf-8") as fh:
        cases = json.load(fh)
    dirs, mds = {}, {}
    for ident in {inst["fmu"] for case in cases for inst in case["instances"]}:
        dirs[ident] = extract(fmus[ident], unzipdir=tempfile.mkdtemp(prefix=f"{ident}_",
                                                                   dir=sys.argv[3]))
        mds[ident] = read_model_description(fmus[ident])
    env0 = 1
    for i, case in enumerate(cases):
        emit({"start": i})
        emit({"case": i, "calls": run_case(case, fmus, dirs, mds, env0)})
        env0 += len(case["instances"])
    emit({"end": len(cases)})
    sys.stderr.flush()
    # A normal exit: the FMUs registered the cure of pythonfmu's at-exit use-after-free
    # (fmus/python_host.py; test_fuzz.py, test_exit_after_an_fmu_is_clean), so an abnormal exit
    # status here is a failure of the batch.


if __name__ == "__main__":
    main()
