"""What watches a run: the observer interface the master calls at every communication point.

An observer (a recorder, a metrics collector, a progress bar, the state saver) is told the
system and its columns at the start, sees each point k (t = t0 + k h) after the master has
read the outputs, and the run's end status; it may declare the signals it reads at every
point and carry a plain-data state across ``--save-state`` / ``--from-state``. The master
never writes files: observers do. Generic: nothing here knows the domain.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, NamedTuple, Optional, Sequence, Tuple

if TYPE_CHECKING:  # type hints only: the master imports this module
    from orchestrator.core.master import Master
    from orchestrator.core.system import System

__all__ = ["Observer", "SavedPoint", "has_state", "reader_of"]


class SavedPoint(NamedTuple):
    """The point a state file was saved at: the run's scenario, the step counter, the time."""

    scenario: Any
    k: int
    t: float


class Observer:
    """Receives the run's communication points (subclass and override what you need)."""

    def start(self, system: System, columns: Sequence[str]) -> None:
        """Called once after initialization, before the first row."""

    def observe(self, k: int, t: float, master: Master) -> None:
        """Called at each communication point k (t = t0 + k h), k = 0 included."""

    def columns_every_step(self) -> Sequence[str]:
        """``instance.variable`` outputs this observer reads at every point (kept current)."""
        return ()

    def wants_row(self, k: int) -> bool:
        """True if the observer reads whole rows (:meth:`Master.row`) at point k."""
        return False

    def finish(self, status: str, error: Optional[BaseException]) -> None:
        """Called once at the end: status is 'completed', 'failed' or 'interrupted'."""

    def state(self) -> Optional[Any]:
        """The observer's running state as plain JSON data, or None (nothing to carry).

        Saved in a state file (``--save-state``) after the observer has seen the point.
        """
        return None

    @classmethod
    def state_problem(cls, state: Any, point: SavedPoint) -> str:
        """Why ``state`` cannot be a saved state of this class at ``point``, or "".

        What the file alone shows (before any FMU or folder is made; the state file's check,
        :func:`orchestrator.core.state.check_state_schema`). Default: a class without a state
        (:meth:`state` not overridden) has none to check.
        """
        return ""

    def resume_problem(self, k: int, t: float, master: Master, columns: Sequence[str],
                       state: Any) -> str:
        """Why this observer could not resume exactly from ``state`` at point k, or "".

        Called by the master after the FMUs are restored and before any observer starts
        (nothing written yet), with the system's ``columns``: a state must have exactly the
        shape of the one this observer would save. Default: :meth:`state_problem`.
        """
        return type(self).state_problem(state, SavedPoint(master.system.scenario, k, t))

    def resume(self, k: int, t: float, master: Master, state: Optional[Any]) -> None:
        """The first point of a run resumed at point k, with the observer's saved ``state``.

        Default: :meth:`observe` (an observer without state sees the point as a first one).
        """
        self.observe(k, t, master)


def has_state(observer: Observer) -> bool:
    """True if ``observer`` carries a state across a state file (its class has :meth:`state`)."""
    return type(observer).state is not Observer.state


def reader_of(master: Any, columns: Sequence[str]) -> Callable[[], Tuple[Any, ...]]:
    """``read()`` -> the tuple of ``master.value(c)`` for each of ``columns``, at the call.

    The master's own reader (:meth:`orchestrator.core.master.Master.reader`: one C call per
    buffer, made once) where it has one; else (a stand-in with only ``value``, e.g. a replay
    or a test's) the values one by one through ``master.value``, in the order of ``columns``.
    """
    reader = getattr(master, "reader", None)
    if reader is not None:
        return reader(columns)
    value, columns = master.value, tuple(columns)
    return lambda: tuple([value(c) for c in columns])
