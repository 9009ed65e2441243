"""Interoperability: the system in other tools and other masters.

* :mod:`.export`: the scenario as an SSP package or a DNV OSP system structure;
* :mod:`.libcosim_run`: an exported system in libcosim (libcosimpy);
* :mod:`.fmpy_ssp_run`: an exported SSP in fmpy's own SSP master, with the workarounds for its
  limitations;
* :mod:`.ecos_run`: an exported SSP in ECOS (ecospy): its Python API, its program, proxyfmu;
* :mod:`.container`: one container FMU of the exported system (fmu_manipulation_toolbox);
* :mod:`.sampled`: what the other masters give back (:class:`~.sampled.SampledRun`);
* :mod:`.replay`: the recorded inputs of one instance as an fmpy input CSV (one FMU alone).

The core (scenario, system, master, recorder, run) does not import this package.
"""
