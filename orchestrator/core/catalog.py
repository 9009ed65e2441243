"""Known FMUs: the declarations a domain registers for the FMUs it builds.

The core checks every FMU against its modelDescription (types, ranges, causality, units).
An FMU can also carry checks the modelDescription cannot state (open bounds, choices,
cross-parameter rules such as ``latency <= history``): a domain package registers a
:class:`Catalog` that maps a model identifier to a declaration (:class:`Declared`), and the
core applies those checks before anything runs, with the messages the FMU itself would give
at t0. A user's FMU that no catalog declares gets the generic checks only.

The AUV domain registers its catalog through its entry point (:mod:`.domains`), so the
core never imports the domain (tests/test_architecture.py).
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, List, Optional, Protocol, Sequence

from orchestrator.core.domains import load_domains

__all__ = ["Catalog", "Declared", "DeclaredParameter", "declared", "register"]


class DeclaredParameter(Protocol):
    """One declared parameter: its name, start value and its own check."""

    name: str
    start: Any

    def check(self, value: Any, where: str = "") -> None:
        """Raise ``ValueError`` naming the parameter if ``value`` is not allowed."""


class Declared(Protocol):
    """A declared FMU: its parameters, the name its messages use and a cross-parameter check.

    Attributes
    ----------
    parameters : sequence of DeclaredParameter
    component : str
        The name the component's messages use (``plant``, ``controller``).
    check : callable or None
        ``check(values)`` with the parameters as attributes; raises ``ValueError``.
    """

    parameters: Sequence[DeclaredParameter]
    component: str
    check: Optional[Callable[[Any], None]]


class Catalog(Protocol):
    """What a domain registers: the declaration of a model identifier, or None."""

    def declaration(self, model_identifier: str) -> Optional[Declared]:
        """The declaration of the FMU ``model_identifier``, or None (not one of this domain's)."""


_CATALOGS: List[Catalog] = []


def register(catalog: Catalog) -> None:
    """Add ``catalog`` (once; registering the same object again changes nothing)."""
    if all(c is not catalog for c in _CATALOGS):
        _CATALOGS.append(catalog)


def declared(model_identifier: str, parameter_names: Iterable[str]) -> Optional[Declared]:
    """The registered declaration of an FMU, if its parameters are the declared ones.

    An FMU with a known model identifier but other parameters (a user's FMU that happens to
    share the name) is not taken for the declared one: None.
    """
    load_domains()  # the domains' catalogs (orchestrator/core/domains.py)
    names = set(parameter_names)
    for catalog in _CATALOGS:
        spec = catalog.declaration(model_identifier)
        if spec is not None and names == {p.name for p in spec.parameters}:
            return spec
    return None
