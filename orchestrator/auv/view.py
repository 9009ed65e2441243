"""A 3-D replay of runs as one self-contained HTML file (``auv-cosim view DIR``, issue #32).

The replay (:func:`write_replay`) is a plotly figure written with plotly.js inside the file
(``include_plotlyjs=True``, about 4.7 MB): it opens offline, from disk, with no server. On top,
one 3-D scene per run (several runs: one scene each, side by side, e.g. a study's controllers
on one scenario, :mod:`orchestrator.study.replay`); below, the tracking errors and the
commands of every run against time. A slider and play / pause buttons step through the
animation frames; each frame moves, in every scene,

* the vehicle (a marker and its nose, a segment of length delta_0 / 2 along its body x axis
  from psi and theta) and the target (a marker), each over its whole path (drawn thin);
* the line of sight vehicle -> target, labelled with the range delta;
* the range band: two rings of radius delta_0 about the target, one in its horizontal plane
  and one in the vertical plane through the line of sight (so a vehicle at the stand-off range
  sits on the vertical ring; the band's width, 0.05 m in the paper, is too thin to see at the
  scene's scale and is drawn as dashed lines in the range-error panel);
* the current at the vehicle as an arrow (a line and a cone) of length 1.5 delta_0 for the
  largest speed of the run (:func:`current_of` says where the current is read from);
* a vertical time marker in each 2-D panel.

Axes: the scene's x is eta (east), y is xi (north) and z is zeta (depth, drawn downwards), all
at one scale (``aspectmode="data"``): north-east-down drawn so, the picture is not mirrored (a
plot of xi, eta, zeta with z reversed, as Figure 5, is). Frames (:func:`frame_times`): at
most :data:`MAX_FRAMES`, at every k-th recorded time of the longest run, k = ceil(n / MAX_FRAMES),
and at its last; a shorter run (a case that ended early) stays at its last row. The 2-D curves
are thinned the same way to at most :data:`MAX_POINTS` points.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from orchestrator.auv.plots import (
    ResultsError,
    _band_and_settling,
    _delta_0,
    _roles,
    _summary,
    by_role,
    load_results,
)
from orchestrator.core.errors import AuvCosimError
from orchestrator.core.output import write_text_atomic

__all__ = ["MAX_FRAMES", "MAX_POINTS", "NEEDED", "NoPlotlyError", "REPLAY", "Track",
           "current_of",
           "frame_times", "replay_figure", "replay_run", "track_from_run", "write_replay"]

log = logging.getLogger(__name__)

REPLAY = "replay.html"
MAX_FRAMES = 300
MAX_POINTS = 2000
#: The columns a replay needs (by role); the attitude (plant.psi, plant.theta) is optional.
NEEDED = ("time", "plant.xi", "plant.eta", "plant.zeta", "target.xi_d", "target.eta_d",
          "target.zeta_d", "target.delta_true", "target.alpha_true", "target.beta_true",
          "controller.tau_u", "controller.tau_q", "controller.tau_r")
COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2",
           "#17becf")
RING_POINTS = 49


class NoPlotlyError(AuvCosimError, ImportError):
    """plotly, which draws the replay, is not installed (it is the optional extra ``view``)."""


def _plotly() -> Tuple[Any, Any]:
    """``plotly.graph_objects`` and ``plotly.subplots.make_subplots``.

    Raises
    ------
    NoPlotlyError
        plotly is not installed (one line saying how to install it).
    """
    try:
        import plotly.graph_objects as go
        from plotly.subplots import make_subplots
    except ImportError:
        raise NoPlotlyError("the replay needs plotly: pip install 'antsmc-auv[view]' (or "
                            "pip install plotly)") from None
    return go, make_subplots


@dataclass
class Track:
    """One run to replay.

    Attributes
    ----------
    label : str
        Its name in the legend and the scene's title (a folder's name, a controller).
    columns : dict
        ``<role>.<variable>`` -> numpy array, at least :data:`NEEDED`.
    delta_0 : float
        The stand-off range [m].
    band : (float, float, float)
        The band of |delta - delta_0| [m], |alpha|, |beta| [rad].
    current : (array, array, array) or None
        The current (xi, eta, zeta components [m/s]) at each row; None: not known.
    current_from : str
        Where the current was read from (shown in the legend).
    note : str
        A line for the scene's title (the verdict).
    """

    label: str
    columns: Dict[str, Any]
    delta_0: float
    band: Tuple[float, float, float] = (0.05, 0.01, 0.01)
    current: Optional[Tuple[Any, Any, Any]] = None
    current_from: str = ""
    note: str = ""
    _checked: bool = field(default=False, repr=False)

    def check(self, where: str) -> None:
        """Raise :class:`ResultsError` naming ``where`` if a needed column is missing or empty."""
        missing = [c for c in NEEDED if c not in self.columns]
        if missing:
            raise ResultsError(f"{where}: results lack the columns {', '.join(missing)}")
        if len(self.columns["time"]) == 0:
            raise ResultsError(f"{where}: results have no rows")
        self._checked = True


def _plant_module(fmu: str) -> Any:
    """The component module of a plant FMU of this project, or None."""
    from orchestrator.auv.roles import identifier

    name = identifier(str(fmu))
    if name == "AuvPlant":
        from components import plant

        return plant
    if name == "Remus100Plant":
        from components import remus100

        return remus100
    return None


def current_of(r: Dict[str, Any], summary: Dict[str, Any]
               ) -> Tuple[Optional[Tuple[Any, Any, Any]], str]:
    """The current the vehicle met at each row of a run, and where it was read from.

    In this order: the recorded outputs connected to the plant's inputs ``V_c_xi_in``,
    ``V_c_eta_in``, ``V_c_zeta_in`` when the plant takes its current from them (the
    ``OceanCurrent`` FMU, docs/current.md); else the plant's parameters in the run's scenario
    (summary.json), their defaults taken from the plant's declarations (AuvPlant: ``V_c_xi``,
    ``V_c_eta``, ``V_c_zeta``; Remus100Plant: the same with ``current_source = 1``, else the
    speed ``V_c`` towards ``beta_c``). ``(None, reason)`` when none applies.
    """
    import numpy as np

    n = len(r["time"])
    try:
        scenario = summary["scenario"]
        plant_name = (summary.get("roles") or {}).get("plant") or "plant"
        spec = scenario["instances"][plant_name]
        params = dict(spec.get("parameters") or {})
        connections = list(scenario.get("connections") or [])
    except (KeyError, TypeError, AttributeError):
        return None, "current not known (no scenario in summary.json)"
    module = _plant_module(spec.get("fmu", ""))
    if module is None:
        return None, f"current not known (plant FMU {spec.get('fmu')!r})"
    defaults = {v.name: v.start for v in module.PARAMETERS}
    p = {**defaults, **params}
    source = int(p.get("current_source", 0))
    from_inputs = source == (2 if module.__name__.endswith("remus100") else 1)
    if from_inputs:
        found = {}
        for c in connections:
            src, _, dst = str(c).partition(" -> ")
            for k in ("xi", "eta", "zeta"):
                if dst.strip() == f"{plant_name}.V_c_{k}_in" and src.strip() in r:
                    found[k] = np.asarray(r[src.strip()], dtype=float)
        if len(found) == 3:
            return (found["xi"], found["eta"], found["zeta"]), "current: recorded (inputs)"
        return None, "current not known (its inputs were not recorded)"
    if module.__name__.endswith("remus100") and source == 0:
        v, b = float(p["V_c"]), float(p["beta_c"])
        vec = (v * math.cos(b), v * math.sin(b), 0.0)
    else:
        vec = (float(p["V_c_xi"]), float(p["V_c_eta"]), float(p["V_c_zeta"]))
    return tuple(np.full(n, x) for x in vec), "current: the plant's parameters"  # type: ignore


def track_from_run(folder: Path, label: Optional[str] = None) -> Track:
    """The :class:`Track` of the run recorded in ``folder`` (results.csv, summary.json).

    Raises
    ------
    ResultsError
        No readable results, or the columns of :data:`NEEDED` missing (naming the folder).
    """
    folder = Path(folder)
    summary = _summary(folder)
    r = by_role(load_results(folder), _roles(summary))
    band, _ = _band_and_settling(summary)
    verdict = summary.get("verdict") if isinstance(summary.get("verdict"), dict) else {}
    note = str(verdict.get("verdict") or summary.get("status") or "")
    track = Track(label or folder.resolve().name, r, _delta_0(summary), tuple(band),  # type: ignore
                  note=note)
    track.check(str(folder))
    track.current, track.current_from = current_of(r, summary)
    return track


def thin(n: int, most: int) -> List[int]:
    """Row indices: every k-th of ``n`` rows, k = ceil(n / most), and the last (<= most + 1)."""
    every = max(1, -(-n // max(1, most)))
    idx = list(range(0, n, every))
    if idx[-1] != n - 1:
        idx.append(n - 1)
    return idx


def frame_times(tracks: Sequence[Track], most: int = MAX_FRAMES) -> List[float]:
    """The times of the frames: those of the longest run thinned to ``most`` (module notes)."""
    longest = max(tracks, key=lambda tr: float(tr.columns["time"][-1]))
    t = longest.columns["time"]
    idx = thin(len(t), most)
    if len(idx) > most:  # the last row replaces the last regular one: exactly ``most``
        del idx[-2]
    return [float(t[i]) for i in idx]


def _rows_at(t: Any, times: Sequence[float]) -> Any:
    """For each frame time, the last row of ``t`` at or before it (the first row before it)."""
    import numpy as np

    i = np.searchsorted(np.asarray(t), np.asarray(times) + 1e-9, side="right") - 1
    return np.clip(i, 0, len(t) - 1)


def _ring(centre: Tuple[float, float, float], radius: float, u: Tuple[float, float, float],
          v: Tuple[float, float, float]) -> Tuple[List[float], List[float], List[float]]:
    """A circle in the plane of unit vectors u, v (NED) about ``centre``: (xi, eta, zeta)."""
    a = [2.0 * math.pi * k / (RING_POINTS - 1) for k in range(RING_POINTS)]
    return tuple([centre[j] + radius * (math.cos(x) * u[j] + math.sin(x) * v[j]) for x in a]
                 for j in range(3))  # type: ignore


class _Scene:
    """The animated traces of one track in one scene (each a dict per frame)."""

    def __init__(self, tr: Track, scene: str, colour: str, rows: Any) -> None:
        import numpy as np

        self.tr, self.scene, self.colour, self.rows = tr, scene, colour, rows
        c = tr.columns
        self.p = np.column_stack([c["plant.xi"], c["plant.eta"], c["plant.zeta"]])
        self.q = np.column_stack([c["target.xi_d"], c["target.eta_d"], c["target.zeta_d"]])
        self.att = (c.get("plant.psi"), c.get("plant.theta"))
        if tr.current is not None:
            self.vc = np.column_stack([np.asarray(x, dtype=float) for x in tr.current])
            top = float(np.max(np.linalg.norm(self.vc, axis=1)))
            self.scale = 1.5 * tr.delta_0 / top if top > 0 else 0.0
        else:
            self.vc, self.scale = None, 0.0

    def _xyz(self, pts: Any) -> Dict[str, Any]:
        """Plot coordinates of NED points: x = eta (east), y = xi (north), z = zeta (down)."""
        import numpy as np

        pts = np.atleast_2d(np.asarray(pts, dtype=float))
        return {"type": "scatter3d", "x": pts[:, 1].tolist(), "y": pts[:, 0].tolist(),
                "z": pts[:, 2].tolist()}

    def static(self, go: Any, legend: bool) -> List[Any]:
        """The whole paths (static)."""
        idx = thin(len(self.p), MAX_POINTS)
        path, target = (dict(self._xyz(pts)) for pts in (self.p[idx], self.q[idx]))
        for d in (path, target):
            del d["type"]
        return [go.Scatter3d(**path, mode="lines", scene=self.scene,
                             line={"color": self.colour, "width": 3},
                             name=f"{self.tr.label}: vehicle path and errors",
                             legendgroup=self.tr.label, hoverinfo="skip"),
                go.Scatter3d(**target, mode="lines", scene=self.scene,
                             line={"color": "#777777", "width": 2, "dash": "dash"},
                             name="target path", legendgroup="target path",
                             showlegend=legend, hoverinfo="skip")]

    def geometry(self, k: int) -> List[Dict[str, Any]]:
        """The coordinates of the moving traces at frame ``k`` (in :meth:`moving`'s order)."""
        import numpy as np

        i = int(self.rows[k])
        p, q, d0 = self.p[i], self.q[i], self.tr.delta_0
        los = q - p
        rng = float(np.linalg.norm(los))
        psi, theta = self.att
        if psi is not None and theta is not None:
            ps, th = float(psi[i]), float(theta[i])
            nose = p + 0.5 * d0 * np.array([math.cos(th) * math.cos(ps),
                                            math.cos(th) * math.sin(ps), -math.sin(th)])
        else:
            nose = p
        h = math.hypot(los[0], los[1])
        e_h = (los[0] / h, los[1] / h, 0.0) if h > 1e-9 else (1.0, 0.0, 0.0)
        ring_h = _ring(tuple(q), d0, (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
        ring_v = _ring(tuple(q), d0, e_h, (0.0, 0.0, 1.0))
        out = [self._xyz([p, nose]), self._xyz([q]),
               {**self._xyz([p, q]), "text": [f"delta = {rng:.3f} m"] * 2},
               {"type": "scatter3d", "x": ring_h[1], "y": ring_h[0], "z": ring_h[2]},
               {"type": "scatter3d", "x": ring_v[1], "y": ring_v[0], "z": ring_v[2]}]
        if self.vc is not None:
            v = self.vc[i]
            tip = p + self.scale * v
            speed = float(np.linalg.norm(v))
            u = v / speed if speed > 0 else v
            out.append({**self._xyz([p, tip]), "text": [f"current {speed:.2f} m/s"] * 2})
            out.append({"type": "cone", "x": [tip[1]], "y": [tip[0]], "z": [tip[2]],
                        "u": [u[1]], "v": [u[0]], "w": [u[2]]})
        return out

    def moving(self, go: Any, legend: bool) -> List[Any]:
        """The traces that move, at the first frame (the legend's entries if ``legend``)."""
        g = [{k: v for k, v in d.items() if k != "type"} for d in self.geometry(0)]
        sc, col = self.scene, self.colour
        out = [
            go.Scatter3d(**g[0], mode="lines+markers", scene=sc,
                         line={"color": col, "width": 8},
                         marker={"size": [7, 0.1], "color": col},
                         name="vehicle (nose: delta_0/2 along its x axis)",
                         legendgroup="vehicle", showlegend=legend,
                         hovertext=f"{self.tr.label}: vehicle", hoverinfo="text"),
            go.Scatter3d(**g[1], mode="markers", scene=sc,
                         marker={"size": 6, "color": "#222222", "symbol": "diamond"},
                         name="target", legendgroup="target", showlegend=legend,
                         hoverinfo="name"),
            go.Scatter3d(**g[2], mode="lines", scene=sc, line={"color": "#ff7f0e", "width": 4},
                         name="line of sight", legendgroup="los", showlegend=legend,
                         hoverinfo="text"),
            go.Scatter3d(**g[3], mode="lines", scene=sc, line={"color": "#2ca02c", "width": 3},
                         name=f"delta_0 = {self.tr.delta_0:g} m about the target (two rings)",
                         legendgroup="ring", showlegend=legend, hoverinfo="skip"),
            go.Scatter3d(**g[4], mode="lines", scene=sc, line={"color": "#98df8a", "width": 3},
                         name="delta_0 ring, vertical", legendgroup="ring", showlegend=False,
                         hoverinfo="skip"),
        ]
        if self.vc is not None:
            out.append(go.Scatter3d(**g[5], mode="lines", scene=sc,
                                    line={"color": "#17becf", "width": 5},
                                    name=f"current at the vehicle ({self.tr.current_from})",
                                    legendgroup="current", showlegend=legend,
                                    hoverinfo="text"))
            out.append(go.Cone(**g[6], anchor="tip", sizemode="absolute",
                               sizeref=0.4 * self.tr.delta_0, showscale=False, scene=sc,
                               colorscale=[[0, "#17becf"], [1, "#17becf"]], hoverinfo="skip",
                               name="current", legendgroup="current", showlegend=False))
        return out


def replay_figure(tracks: Sequence[Track], title: str, most: int = MAX_FRAMES) -> Any:
    """The replay of ``tracks`` as a plotly figure with animation frames (module notes).

    Raises
    ------
    ResultsError
        No track, or a track without the needed columns.
    """
    import numpy as np

    go, make_subplots = _plotly()
    if not tracks:
        raise ResultsError(f"{title}: nothing to replay")
    for tr in tracks:
        if not tr._checked:
            tr.check(tr.label)
    n = len(tracks)
    panels = (("range error delta - delta_0 [m]", "m"), ("bearings alpha (solid), "
                                                        "beta (dotted) [rad]", "rad"),
              ("thrust tau_u [N]", "N"), ("moments tau_q (solid), tau_r (dotted) [N m]", "N m"))
    specs = [[{"type": "scene"} for _ in range(n)]] + [
        [{"type": "xy", "colspan": n}] + [None] * (n - 1) for _ in panels]
    fig = make_subplots(rows=1 + len(panels), cols=n, specs=specs, shared_xaxes=False,
                        row_heights=[0.52] + [0.12] * len(panels), vertical_spacing=0.035,
                        horizontal_spacing=0.01,
                        subplot_titles=[f"{tr.label}" + (f" ({tr.note})" if tr.note else "")
                                        for tr in tracks] + [p for p, _ in panels])
    times = frame_times(tracks, most)
    scenes = [_Scene(tr, "scene" if j == 0 else f"scene{j + 1}", COLOURS[j % len(COLOURS)],
                     _rows_at(tr.columns["time"], times)) for j, tr in enumerate(tracks)]
    for j, s in enumerate(scenes):
        for trace in s.static(go, j == 0):
            fig.add_trace(trace, row=1, col=j + 1)
    # the 2-D curves (static) and their y ranges (fixed: the time markers must not rescale them)
    lo_hi: List[List[float]] = [[math.inf, -math.inf] for _ in panels]
    t_end = max(times)
    t_start = min(float(tr.columns["time"][0]) for tr in tracks)
    for s, tr in zip(scenes, tracks):
        c = tr.columns
        idx = thin(len(c["time"]), MAX_POINTS)
        t = c["time"][idx]
        curves = ((0, c["target.delta_true"] - tr.delta_0, "delta - delta_0", None),
                  (1, c["target.alpha_true"], "alpha", None),
                  (1, c["target.beta_true"], "beta", "dot"),
                  (2, c["controller.tau_u"], "tau_u", None),
                  (3, c["controller.tau_q"], "tau_q", None),
                  (3, c["controller.tau_r"], "tau_r", "dot"))
        for row, y, what, dash in curves:
            y = np.asarray(y, dtype=float)[idx]
            finite = y[np.isfinite(y)]
            if finite.size:
                lo_hi[row][0] = min(lo_hi[row][0], float(finite.min()))
                lo_hi[row][1] = max(lo_hi[row][1], float(finite.max()))
            fig.add_trace(go.Scatter(x=t, y=y, mode="lines", name=f"{tr.label}: {what}",
                                     line={"color": s.colour, "width": 1.3, "dash": dash},
                                     legendgroup=tr.label, showlegend=False),
                          row=2 + row, col=1)
        b = tr.band[0]
        for sign in (1, -1):
            fig.add_trace(go.Scatter(x=[t_start, t_end], y=[sign * b] * 2, mode="lines",
                                     line={"color": "#888888", "width": 0.8, "dash": "dash"},
                                     hoverinfo="skip", showlegend=False,
                                     name=f"band {b:g} m"), row=2, col=1)
    ranges = []
    for lo, hi in lo_hi:
        if not math.isfinite(lo):
            lo, hi = -1.0, 1.0
        pad = 0.05 * max(hi - lo, 1e-9)
        ranges.append((lo - pad, hi + pad))
    # the moving traces: first the scenes', then one time marker per 2-D panel
    first = len(fig.data)
    for j, s in enumerate(scenes):
        for trace in s.moving(go, legend=j == 0 or (s.vc is not None
                                                    and all(o.vc is None for o in scenes[:j]))):
            fig.add_trace(trace, row=1, col=j + 1)
    for row, (lo, hi) in enumerate(ranges):
        fig.add_trace(go.Scatter(x=[times[0]] * 2, y=[lo, hi], mode="lines",
                                 line={"color": "black", "width": 1.2}, hoverinfo="skip",
                                 showlegend=False, name="time"), row=2 + row, col=1)
    moving = list(range(first, len(fig.data)))
    frames = []
    for k, t_k in enumerate(times):
        data = [g for s in scenes for g in s.geometry(k)]
        data += [{"type": "scatter", "x": [t_k] * 2, "y": [lo, hi]} for lo, hi in ranges]
        frames.append(go.Frame(data=data, traces=moving, name=str(k)))
    fig.frames = frames
    _layout(fig, scenes, ranges, times, title, n, len(panels))
    return fig


def _scene_layout(s: _Scene) -> Dict[str, Any]:
    """A scene: east, north, depth (reversed: down is down), one scale, its box padded."""
    import numpy as np

    pts = np.vstack([s.p, s.q])
    lo, hi = np.nanmin(pts, axis=0), np.nanmax(pts, axis=0)
    pad = 1.6 * s.tr.delta_0  # the rings and the current's arrow stay inside
    axis = {"showbackground": True, "backgroundcolor": "#f3f6fa", "gridcolor": "#d0d7e2"}
    return {
        "xaxis": {**axis, "title": {"text": "eta, east [m]"},
                  "range": [float(lo[1] - pad), float(hi[1] + pad)]},
        "yaxis": {**axis, "title": {"text": "xi, north [m]"},
                  "range": [float(lo[0] - pad), float(hi[0] + pad)]},
        "zaxis": {**axis, "title": {"text": "zeta, depth [m]"},
                  "range": [float(hi[2] + pad), float(lo[2] - pad)]},  # reversed: z down
        "aspectmode": "data",
        "camera": {"eye": {"x": 1.55, "y": -1.15, "z": 0.6}},
    }


def _layout(fig: Any, scenes: Sequence[_Scene], ranges: Sequence[Tuple[float, float]],
            times: Sequence[float], title: str, n: int, panels: int) -> None:
    """Scenes, axes, the slider and the play / pause buttons."""
    layout: Dict[str, Any] = {}
    for s in scenes:
        layout[s.scene] = _scene_layout(s)
    for row in range(panels):
        key = "xaxis" if row == 0 else f"xaxis{row + 1}"
        yk = "yaxis" if row == 0 else f"yaxis{row + 1}"
        layout[key] = {"range": [times[0], times[-1]], "showticklabels": row == panels - 1,
                       **({} if row == 0 else {"matches": "x"})}
        layout[yk] = {"range": list(ranges[row])}
    layout[f"xaxis{panels}"]["title"] = {"text": "t [s]", "standoff": 2}
    redraw = {"frame": {"duration": 0, "redraw": True}, "mode": "immediate",
              "transition": {"duration": 0}}
    steps = [{"method": "animate", "label": f"{t:.1f}", "args": [[str(k)], redraw]}
             for k, t in enumerate(times)]
    # the legend inside the figure's top right and the slider in the bottom margin: neither
    # moves the plot area (an automatic margin would shift it as frames change the traces)
    fig.update_layout(
        **layout,
        title={"text": title, "x": 0.01, "y": 0.995, "yanchor": "top", "font": {"size": 15}},
        height=1300, margin={"l": 60, "r": 20, "t": 60, "b": 200, "autoexpand": False},
        legend={"orientation": "h", "x": 0.0, "xanchor": "left", "y": -0.105,
                "yanchor": "top", "font": {"size": 11}},
        # every step's label is its time, shown as "t = ... s" above the slider; the labels
        # under the slider (300 of them) are drawn transparent
        sliders=[{"active": 0, "steps": steps, "x": 0.1, "len": 0.9, "y": -0.035,
                  "yanchor": "top", "pad": {"t": 10, "b": 0}, "ticklen": 3,
                  "currentvalue": {"prefix": "t = ", "suffix": " s",
                                   "font": {"size": 13, "color": "#222222"}},
                  "font": {"size": 9, "color": "rgba(0,0,0,0)"}}],
        updatemenus=[{"type": "buttons", "direction": "left", "showactive": False,
                      "x": 0.0, "y": -0.035, "xanchor": "left", "yanchor": "top",
                      "pad": {"t": 45, "r": 0},
                      "buttons": [
                          {"label": "play", "method": "animate",
                           "args": [None, {"frame": {"duration": 60, "redraw": True},
                                           "fromcurrent": True, "mode": "immediate",
                                           "transition": {"duration": 0}}]},
                          {"label": "pause", "method": "animate",
                           "args": [[None], {"frame": {"duration": 0, "redraw": False},
                                             "mode": "immediate",
                                             "transition": {"duration": 0}}]}]}],
    )


def write_replay(tracks: Sequence[Track], out: Path, title: str,
                 most: int = MAX_FRAMES) -> Path:
    """Write the replay of ``tracks`` to ``out`` (one HTML file, plotly.js inside); its path.

    Raises
    ------
    ResultsError
        Nothing to replay, or a track without the needed columns.
    OutputWriteError
        ``out`` could not be written (names it); no temporary file stays.
    """
    fig = replay_figure(tracks, title, most)
    html = fig.to_html(include_plotlyjs=True, full_html=True, auto_play=False,
                       div_id="replay", config={"responsive": True})
    out = Path(out)
    write_text_atomic(out, html)
    log.info("replay of %d run(s), %d frames: %s", len(tracks), len(fig.frames), out)
    return out


def replay_run(folder: Path, out: Optional[Path] = None, most: int = MAX_FRAMES) -> Path:
    """``auv-cosim view DIR`` for a run's folder: ``DIR/replay.html`` (or ``out``).

    Raises
    ------
    ResultsError
        ``folder`` has no readable results or lacks the needed columns.
    OutputWriteError
        The file could not be written.
    """
    folder = Path(folder)
    track = track_from_run(folder)
    summary = _summary(folder)
    name = ((summary.get("scenario") or {}).get("name") if isinstance(summary.get("scenario"),
                                                                        dict) else None)
    title = f"Replay of {folder.resolve().name}" + (f" (scenario {name})" if name else "")
    return write_replay([track], Path(out) if out else folder / REPLAY, title, most)
