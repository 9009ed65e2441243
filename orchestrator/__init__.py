"""Co-simulation master, CLI and direct in-process loop of the ANTSMC AUV system.

Python API: :mod:`orchestrator.api` (``from orchestrator.api import run, study``; a name
``orchestrator.run`` would be the module of the main job, orchestrator/run.py).

The composition root: the core (:mod:`orchestrator.core`) knows nothing of AUVs; the AUV
domain (:mod:`orchestrator.auv`) declares its scenario tables and FMUs to it here, once, for
every entry point.
"""

from orchestrator.auv.domain import register as _register_domain

_register_domain()
