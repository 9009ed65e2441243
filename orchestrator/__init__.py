"""Co-simulation master, CLI and direct in-process loop of the ANTSMC AUV system.

Python API (:mod:`orchestrator.api`): ``from orchestrator import run, study``.
"""

from typing import Any

__all__ = ["run", "study"]


def __getattr__(name: str) -> Any:
    """``run`` and ``study`` of :mod:`orchestrator.api`, imported on first use.

    The CLI and the FMU tools do not pay for numpy and fmpy when they do not need them.
    """
    if name in __all__:
        from orchestrator import api

        return getattr(api, name)
    raise AttributeError(f"module 'orchestrator' has no attribute {name!r}")
