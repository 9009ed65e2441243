"""The 3-D replay of a study: its controllers side by side on one scenario (issue #32).

``auv-cosim view STUDY_DIR [--scenario NAME]`` writes ``STUDY_DIR/replay.html`` with one 3-D
scene per controller (:mod:`orchestrator.auv.view`), each the **representative case** of that
controller on the scenario, as the report picks them (:mod:`orchestrator.study.traces`: the
first grid value, sample and noise seed, the same situation for every controller), read from
``study.json``. The scenario is ``--scenario``, by default the study's first.

Each case is read, in this order, from

1. its kept results folder ``cases/<id>/`` (``auv-cosim study --keep-results``): every recorded
   row, the attitude (the vehicle's nose) and the current (``summary.json``);
2. else its trace ``traces/<id>.csv``, which every study keeps (thinned to at most 1500 rows;
   no attitude, no current: the scenes then draw neither), its stand-off range from
   ``controllers.json`` as the report takes it.

Nothing is run again. A case with neither is left out and named in the log; none at all is a
:class:`~orchestrator.auv.plots.ResultsError` (exit status 2).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from orchestrator.auv.plots import ResultsError
from orchestrator.auv.view import MAX_FRAMES, REPLAY, Track, track_from_run, write_replay
from orchestrator.core.reading import json_or_none
from orchestrator.study.traces import TRACES, read_trace

__all__ = ["STUDY_FILE", "is_study", "replay_study", "study_tracks"]

log = logging.getLogger(__name__)

STUDY_FILE = "study.json"


def is_study(folder: Path) -> bool:
    """Whether ``folder`` is a study's folder (it has ``study.json``)."""
    return (Path(folder) / STUDY_FILE).is_file()


def _verdicts(folder: Path) -> Dict[str, str]:
    """Each case id's verdict (or status) in kpis.csv; {} without one."""
    from orchestrator.study.columns import read_rows

    try:
        rows = read_rows(folder / "kpis.csv")
    except (OSError, ValueError):  # StudyError is a ValueError: the verdicts are left out
        return {}
    return {r.get("case", ""): r.get("verdict") or r.get("status") or "" for r in rows}


def study_tracks(folder: Path, scenario: Optional[str] = None) -> Tuple[str, List[Track]]:
    """The scenario and the tracks of its representative cases (module notes), in study order.

    Raises
    ------
    ResultsError
        No readable study.json, an unknown scenario, or no case with results or a trace.
    """
    folder = Path(folder)
    meta = json_or_none(folder / STUDY_FILE)
    if not isinstance(meta, dict):
        raise ResultsError(f"{folder / STUDY_FILE}: not a readable study file")
    reps = [r for r in meta.get("representatives") or [] if isinstance(r, dict)]
    scenarios = list(dict.fromkeys(str(r.get("scenario")) for r in reps))
    if not scenarios:
        raise ResultsError(f"{folder / STUDY_FILE}: no representative cases")
    name = scenario if scenario is not None else scenarios[0]
    if name not in scenarios:
        raise ResultsError(f"{folder}: no scenario {name!r} in the study; it has "
                           f"{', '.join(scenarios)}")
    saved = json_or_none(folder / "controllers.json")
    ctrl = (saved.get("controllers") if isinstance(saved, dict) else None) or {}
    band = tuple(((meta.get("scenarios") or {}).get(name) or {}).get("band")
                 or (0.05, 0.01, 0.01))
    verdicts = _verdicts(folder)
    tracks: List[Track] = []
    for r in reps:
        if str(r.get("scenario")) != name:
            continue
        cid, controller = str(r.get("case")), str(r.get("controller"))
        kept = folder / "cases" / cid
        track: Optional[Track] = None
        if kept.is_dir():
            try:
                track = track_from_run(kept, label=controller)
            except ResultsError as exc:
                log.info("case %s: its kept folder is not used: %s", cid, exc)
        if track is None:
            track = _from_trace(folder / TRACES / f"{cid}.csv", controller, ctrl, name, band)
        if track is None:
            log.warning("case %s (%s on %s): no results and no trace; left out", cid,
                        controller, name)
            continue
        track.note = verdicts.get(cid) or track.note
        tracks.append(track)
    if not tracks:
        raise ResultsError(f"{folder}: no results or trace of scenario {name!r} "
                           f"(expected in {folder / TRACES}/ or {folder / 'cases'}/)")
    return name, tracks


def _from_trace(path: Path, controller: str, ctrl: Dict[str, Any], scenario: str,
                band: Any) -> Optional[Track]:
    """A track from a study's trace, or None (absent, unreadable, columns missing)."""
    columns = read_trace(path)
    if columns is None:
        return None
    params = (((ctrl.get(controller) or {}).get("by_scenario") or {}).get(scenario)) or {}
    try:
        delta_0 = float(params.get("delta_0", 4.0))  # the FMUs' default stand-off (as the report)
    except (TypeError, ValueError):
        delta_0 = 4.0
    track = Track(controller, columns, delta_0, tuple(float(b) for b in band),  # type: ignore
                  current_from="current not in the study's trace (use --keep-results)")
    try:
        track.check(str(path))
    except ResultsError as exc:
        log.warning("%s", exc)
        return None
    return track


def replay_study(folder: Path, out: Optional[Path] = None, scenario: Optional[str] = None,
                 most: int = MAX_FRAMES) -> Path:
    """``auv-cosim view STUDY_DIR``: the replay of one scenario's representative cases.

    Raises
    ------
    ResultsError
        See :func:`study_tracks`.
    OutputWriteError
        The file could not be written.
    """
    folder = Path(folder)
    name, tracks = study_tracks(folder, scenario)
    meta = json_or_none(folder / STUDY_FILE) or {}
    title = (f"Study {meta.get('name', folder.name)}: scenario {name}, the representative "
             f"case of each of {len(tracks)} controller(s)")
    return write_replay(tracks, Path(out) if out else folder / REPLAY, title, most)
