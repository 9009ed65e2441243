"""The one base class of every error this project raises on purpose (issue #21).

``except AuvCosimError`` catches them all: bad input (``ScenarioError`` and its kinds, an
unusable ``.fmu`` file, an output folder that cannot be written, a results folder that cannot
be plotted, an export that cannot be written), a failed run (``MasterError``), a full disk
(``OutputWriteError``), a failed build (``BuildError``), the interop hosts' failures. Each
keeps its standard base as well (``ValueError``, ``RuntimeError``, ``OSError``), so existing
``except ValueError`` code goes on working. Standard library only, and it imports nothing: any
module may import it.
"""

__all__ = ["AuvCosimError"]


class AuvCosimError(Exception):
    """An error of auv-cosim (see the module notes); its text is one line naming the culprit."""
