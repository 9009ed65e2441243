"""The one base class of every error this project raises on purpose (issue #21).

``except AuvCosimError`` catches them all: bad input (``ScenarioError`` and its kinds, an
unusable ``.fmu`` file, an output folder that cannot be written, a results folder that cannot
be plotted, an export that cannot be written), a failed run (``MasterError``), a full disk
(``OutputWriteError``), a failed build (``BuildError``), the interop hosts' failures. Each
keeps its standard base as well (``ValueError``, ``RuntimeError``, ``OSError``), so existing
``except ValueError`` code goes on working. Standard library only, and it imports nothing: any
module may import it.
"""

__all__ = ["AuvCosimError", "MasterError"]


class AuvCosimError(Exception):
    """An error of auv-cosim (see the module notes); its text is one line naming the culprit."""


class MasterError(AuvCosimError, RuntimeError):
    """An FMI call failed during the run.

    Attributes
    ----------
    instance, call : str
        Instance name and FMI function.
    time : float
        Communication point of the failure [s].
    fmu_message : str
        The FMU's last warning/error log message.
    fmu_category : str
        The FMI log category of that message (an FMU may declare categories that say the kind
        of failure, e.g. ``logSingular``; else ``logStatusError`` or '').
    """

    def __init__(self, instance: str, call: str, time: float, status: str, fmu_message: str,
                 fmu_category: str = ""):
        self.instance, self.call, self.time = instance, call, time
        self.status, self.fmu_message, self.fmu_category = status, fmu_message, fmu_category
        text = f"instance {instance!r}: {call} at t = {time:.6g} s returned {status}"
        if fmu_message:
            text += f": {fmu_message}"
        super().__init__(text)
