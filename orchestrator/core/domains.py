"""Domains plug into the core: the entry point group ``auv_cosim.domains``.

A domain (the AUV tracking domain, :mod:`orchestrator.auv`, or a user's) adds scenario tables
(:func:`orchestrator.core.scenario.register_table`) and FMU declarations
(:func:`orchestrator.core.catalog.register`). It declares one function that does so as an
entry point of the group :data:`GROUP` in its package metadata (pyproject.toml)::

    [project.entry-points."auv_cosim.domains"]
    auv = "orchestrator.auv.domain:register"

:func:`load_domains` calls every such function once, the first time the core reads a
scenario or looks for a declaration, so the core imports no domain by name and a domain is
only imported when it is used (not while a command starts up).
"""

from __future__ import annotations

import logging
from importlib.metadata import entry_points
from typing import List

from orchestrator.core.errors import AuvCosimError

__all__ = ["GROUP", "DomainError", "load_domains"]

GROUP = "auv_cosim.domains"
log = logging.getLogger("auv_cosim.domains")
_loaded: List[str] = []


class DomainError(AuvCosimError, ImportError):
    """A declared domain could not be loaded (names the entry point and the reason)."""


def load_domains() -> List[str]:
    """Register every installed domain (once per process); returns their names.

    Raises
    ------
    DomainError
        An entry point of :data:`GROUP` that cannot be imported or whose function fails.
    """
    if _loaded:
        return list(_loaded)
    found = sorted(entry_points(group=GROUP), key=lambda e: e.name)
    for ep in found:
        try:
            ep.load()()
        except Exception as exc:  # an installed plug-in that is broken: say which
            raise DomainError(f"domain {ep.name!r} ({ep.value}, entry point group {GROUP}): "
                              f"{type(exc).__name__}: {exc}") from exc
        log.debug("domain %s registered (%s)", ep.name, ep.value)
    _loaded.extend(ep.name for ep in found)
    if not _loaded:
        _loaded.append("")  # none installed: looked once, the core alone
    return [n for n in _loaded if n]
