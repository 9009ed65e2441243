"""Thin helpers over fmpy's low-level FMI 2.0 co-simulation API.

:func:`load_slave` extracts an FMU, reads its modelDescription and instantiates it with a
logger that keeps every message the FMU sends (instance, status, category, text) and forwards
it to :mod:`logging` (logger ``auv_cosim.fmu``), so a failing call can be reported with the
FMU's own explanation.
"""

from __future__ import annotations

import logging
import shutil
from ctypes import byref
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from fmpy import extract, read_model_description
from fmpy.fmi1 import calloc, free
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

fmu_log = logging.getLogger("auv_cosim.fmu")

STATUS = ("OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING")
_LEVEL = (logging.DEBUG, logging.WARNING, logging.WARNING, logging.ERROR, logging.CRITICAL,
          logging.INFO)


@dataclass
class LogRecord:
    """One message an FMU sent through its logger callback."""

    instance: str
    status: str
    category: str
    message: str


@dataclass
class Slave:
    """An instantiated co-simulation FMU with its model description and captured log."""

    name: str
    path: Path
    fmu: FMU2Slave
    model_description: Any
    unzip_dir: Path
    messages: List[LogRecord] = field(default_factory=list)
    _callbacks: Any = None
    _env: int = 0

    @property
    def variables(self) -> Dict[str, Any]:
        """ScalarVariables by name."""
        return {v.name: v for v in self.model_description.modelVariables}

    def vr(self, name: str) -> int:
        """Value reference of variable ``name`` (resolved from the modelDescription)."""
        return self.variables[name].valueReference

    def last_error(self) -> str:
        """The most recent WARNING-or-worse message of this FMU, or ''."""
        for rec in reversed(self.messages):
            if rec.status in ("WARNING", "DISCARD", "ERROR", "FATAL"):
                return rec.message
        return ""

    def free(self) -> None:
        """Free the instance (errors ignored) and delete the extracted files."""
        try:
            self.fmu.freeInstance()
        except Exception:  # noqa: BLE001 - freeing after a fatal error may fail
            pass
        _SINKS.pop(self._env, None)
        shutil.rmtree(self.unzip_dir, ignore_errors=True)


# One logger function for all FMUs: fmpy's native proxy (which formats variadic messages)
# keeps a single Python target, so messages are routed to their Slave by componentEnvironment.
_SINKS: Dict[int, List[LogRecord]] = {}
_NEXT_ENV = [1]


def _route(env: Any, instance: bytes, status: int, category: bytes, message: bytes) -> None:
    rec = LogRecord(instance.decode(errors="replace") if instance else "",
                    STATUS[status] if 0 <= status < len(STATUS) else str(status),
                    category.decode(errors="replace") if category else "",
                    message.decode(errors="replace") if message else "")
    sink = _SINKS.get(int(env or 0))
    if sink is not None:
        sink.append(rec)
    fmu_log.log(_LEVEL[status] if 0 <= status < len(_LEVEL) else logging.ERROR,
                "[%s] %s: %s", rec.status, rec.instance, rec.message)


_LOGGER = fmi2CallbackLoggerTYPE(_route)


def _make_callbacks(sink: List[LogRecord]) -> Tuple[Any, int]:
    env = _NEXT_ENV[0]
    _NEXT_ENV[0] += 1
    _SINKS[env] = sink
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _LOGGER
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    callbacks.componentEnvironment = env
    try:  # fmpy's proxy formats the variadic message where the platform needs it
        from fmpy.logging import addLoggerProxy
        addLoggerProxy(byref(callbacks))
    except Exception:  # noqa: BLE001 - the plain callback still works
        pass
    return callbacks, env


def load_slave(path: Path, instance_name: str, logging_on: bool = True,
               unzip_dir: Optional[Path] = None) -> Slave:
    """Extract, read and instantiate a co-simulation FMU.

    Parameters
    ----------
    path : Path
        The ``.fmu`` file.
    instance_name : str
        FMI instance name.
    logging_on : bool
        Passed to ``fmi2Instantiate``.
    unzip_dir : Path, optional
        Where to extract (default: a new temporary folder).

    Returns
    -------
    Slave
        The instantiated FMU (call :meth:`Slave.free` when done).
    """
    path = Path(path)
    md = read_model_description(str(path))
    if md.coSimulation is None:
        raise ValueError(f"{path}: not a co-simulation FMU")
    target = extract(str(path), unzipdir=None if unzip_dir is None else str(unzip_dir))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=target,
                    modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=instance_name)
    slave = Slave(instance_name, path, fmu, md, Path(target))
    callbacks, env = _make_callbacks(slave.messages)
    slave._callbacks, slave._env = callbacks, env
    fmu.instantiate(loggingOn=logging_on, callbacks=callbacks)
    return slave
