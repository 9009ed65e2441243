"""The AUV domain's FMUs, declared to the core (:mod:`orchestrator.core.catalog`).

Each FMU this project builds (``fmus.build.SPECS``: plant, target sensor, estimator,
controllers, ocean current) carries its component's own parameter checks; registering this
catalog lets the core apply them before a run, as the FMU would at t0.
"""

from __future__ import annotations

from typing import Any, Optional

from orchestrator.core import catalog

__all__ = ["AUV_CATALOG", "AuvCatalog"]


class AuvCatalog:
    """:class:`orchestrator.core.catalog.Catalog` of the FMUs in ``fmus.build.SPECS``."""

    def declaration(self, model_identifier: str) -> Optional[Any]:
        """The ``FmuSpec`` of one of this project's FMUs, or None."""
        from fmus.build import SPEC_BY_ID  # the build's declarations (pythonfmu not needed)

        return SPEC_BY_ID.get(model_identifier)


AUV_CATALOG = AuvCatalog()


def register() -> None:
    """Declare this project's FMUs to the core (idempotent)."""
    catalog.register(AUV_CATALOG)
