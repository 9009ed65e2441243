"""Co-simulation master, CLI and direct in-process loop of the ANTSMC AUV system.

Python API: :mod:`orchestrator.api` (``from orchestrator.api import run, study``; a name
``orchestrator.run`` would be the module of the main job, orchestrator/run.py).
"""
