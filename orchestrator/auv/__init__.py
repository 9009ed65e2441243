"""The AUV target-tracking domain, beside the generic core (:mod:`orchestrator.core`).

roles (which instance plays plant, target sensor, estimator, controller), kpis (the tracking
KPIs, streamed), verdict (did the vehicle track the target?), metrics (the observer that
feeds both), plots (the paper's figures), catalog (the project's own FMUs: where they are
found and the components' parameter checks), direct (the same components in one Python loop,
the cross-check of the co-simulation). It may import the core; the core never imports it.
"""
