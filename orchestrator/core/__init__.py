"""The generic co-simulation core: it knows FMUs, wiring and time, nothing of AUVs.

scenario (the run's declaration as data), system (FMUs found, checked, wired), master (the
algorithm: Gauss-Seidel or Jacobi fixed steps, events, rates), observer (what watches a run),
recorder (rows to memory or CSV), output (output folders written safely), state (save and
resume), signals (deferred interrupts), lock (one writer per folder), fmi (FMU files and
instances), events (timed modifications), errors (the project's error base). The AUV
tracking domain (roles, KPIs, verdict, figures) is :mod:`orchestrator.auv`; the core imports
none of it (tests/test_architecture.py).
"""
