"""Co-simulation master, CLI and direct in-process loop of the ANTSMC AUV system.

Subpackages: :mod:`orchestrator.core`, the generic co-simulation core (it knows FMUs, wiring
and time, nothing of AUVs); :mod:`orchestrator.auv`, the AUV tracking domain (roles, KPIs,
verdict, figures), which plugs into the core through the entry point group
``auv_cosim.domains`` (:mod:`orchestrator.core.domains`); :mod:`orchestrator.study`, studies;
:mod:`orchestrator.interop`, other hosts. The front ends: ``cli.py`` (``auv-cosim``),
``api.py`` (``from orchestrator.api import run, study``; a name ``orchestrator.run`` would be
the module of the main job, ``run.py``).
"""
