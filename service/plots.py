"""Figures drawn with matplotlib: scenario runs, recordings, Table 3, benchmarks (PNG bytes).

Maps are drawn in the world frame with axes in metres, equal aspect, a scale
bar, and the legend outside the map. matplotlib is the optional ``plot`` extra
(``pip install 'lodestar[plot]'``); without it `MissingMatplotlib` names the fix.
The Pillow pictures of `service.render` (``lodestar plan --png``, the HTTP
render) need no matplotlib.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from planning.errors import InvalidRequest

__all__ = ["MissingMatplotlib", "bench_figure", "replay_figure", "scenario_figure", "table3_figure"]

_ROBOT_COLORS = ("#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")
_OBSTACLE = "#d62728"
_MAX_LEGEND = 12


class MissingMatplotlib(InvalidRequest):
    """``--png`` asked for a figure but matplotlib (the ``plot`` extra) is not installed."""


def _plt() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise MissingMatplotlib("--png needs matplotlib: pip install 'lodestar[plot]'") from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return buf.getvalue()


def _color(k: int) -> str:
    return _ROBOT_COLORS[k % len(_ROBOT_COLORS)]


def _nice(x: float) -> float:
    """The largest 1, 2 or 5 x 10^n not above ``x`` (for scale bars)."""
    e = 10 ** math.floor(math.log10(x))
    return max(m * e for m in (1, 2, 5) if m * e <= x)


def draw_map(ax: Any, occupied: np.ndarray, resolution: float, origin: tuple[float, float]) -> None:
    """Occupancy grid on ``ax`` in metres (blocked dark), equal aspect, a scale bar, labelled axes."""
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    h, w = occupied.shape
    x0, y0 = origin
    ax.imshow(np.where(occupied, 0.18, 1.0), cmap="gray", vmin=0, vmax=1, origin="lower",
              extent=(x0, x0 + w * resolution, y0, y0 + h * resolution), interpolation="nearest")
    ax.set_xlim(x0, x0 + w * resolution)
    ax.set_ylim(y0, y0 + h * resolution)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    bar = _nice(0.2 * w * resolution)
    ax.add_artist(AnchoredSizeBar(ax.transData, bar, f"{bar:g} m", "lower left", pad=0.4, sep=3,
                                  frameon=True, size_vertical=max(resolution * 0.3, bar * 0.02)))


def _legend_outside(ax: Any) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return
    if len(handles) > _MAX_LEGEND:
        handles, labels = handles[:_MAX_LEGEND], labels[:_MAX_LEGEND - 1] + [f"... ({len(labels)} in all)"]
    ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0, fontsize=8)


def _disc(ax: Any, xy: Sequence[float], r: float, color: str, **kw: Any) -> None:
    from matplotlib.patches import Circle

    ax.add_patch(Circle((float(xy[0]), float(xy[1])), r, fill=False, color=color, lw=1.2, **kw))


def _speed(t: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mid-sample times [s] and speeds [m/s] (T-1, N) from positions (T, N, 2)."""
    dt = np.diff(t)[:, None]
    v = np.hypot(*np.moveaxis(np.diff(pos, axis=0), -1, 0)) / np.where(dt > 0, dt, np.nan)
    return 0.5 * (t[1:] + t[:-1]), v


def _separation(log: Any) -> np.ndarray:
    """(T, N) least gap [m] of each robot's disc to any other robot's or obstacle's disc (NaN if none)."""
    pos, r = log.pos, log.robot_radius
    T, n = pos.shape[:2]
    best = np.full((T, n), np.inf)
    for q in range(n):
        if n > 1:
            d = np.hypot(*np.moveaxis(pos - pos[:, q:q + 1], -1, 0)) - r[None, :] - r[q]
            d[:, q] = np.inf
            best[:, q] = np.minimum(best[:, q], np.nanmin(np.where(np.isnan(d), np.inf, d), axis=1))
        if log.track_ids:
            d = (np.hypot(*np.moveaxis(log.track_pos - pos[:, q:q + 1], -1, 0))
                 - log.track_radius[None, :] - r[q])
            best[:, q] = np.minimum(best[:, q], np.nanmin(np.where(np.isnan(d), np.inf, d), axis=1))
    return np.where(np.isfinite(best), best, np.nan)


def _run_figure(plt: Any, title: str, grid: tuple[np.ndarray, float, tuple[float, float]], log: Any,
                paths: Sequence[np.ndarray], starts_goals: Sequence[tuple] | None,
                speeds: Sequence[tuple[np.ndarray, np.ndarray]] | None = None) -> bytes:
    occ, res, origin = grid
    h, w = occ.shape
    aspect = (h * res) / max(w * res, 1e-9)
    fig = plt.figure(figsize=(10, 4.0 + 6.5 * min(max(aspect, 0.25), 1.2)))
    gs = fig.add_gridspec(3, 1, height_ratios=[max(2.0, 4.0 * min(aspect, 1.2) * 1.6), 1, 1], hspace=0.45)
    ax = fig.add_subplot(gs[0])
    draw_map(ax, occ, res, origin)
    n = len(log.robot_ids)
    many = n > _MAX_LEGEND
    for q, rid in enumerate(log.robot_ids):
        c = _color(q)
        if q < len(paths) and len(paths[q]):
            p = np.asarray(paths[q])
            ax.plot(p[:, 0], p[:, 1], "o--", color=c, ms=3, lw=0.8, alpha=0.8,
                    label=None if many else f"{rid} anchors")
        tr = log.pos[:, q]
        tr = tr[np.isfinite(tr[:, 0])]
        if len(tr):
            ax.plot(tr[:, 0], tr[:, 1], "-", color=c, lw=1.6, label=None if many else f"{rid} trajectory")
            _disc(ax, tr[-1], float(log.robot_radius[q]), c)
        if starts_goals is not None:
            (sx, sy), (gx, gy) = starts_goals[q]
            ax.plot([sx], [sy], "s", color=c, ms=5, label="start" if q == 0 else None)
            ax.plot([gx], [gy], "*", color=c, ms=9, label="goal" if q == 0 else None)
    for j in range(len(log.track_ids)):
        tr = log.track_pos[:, j]
        tr = tr[np.isfinite(tr[:, 0])]
        if len(tr):
            ax.plot(tr[:, 0], tr[:, 1], ":", color=_OBSTACLE, lw=1.0, label="obstacles" if j == 0 else None)
            _disc(ax, tr[-1], float(log.track_radius[j]), _OBSTACLE)
    if n and (log.track_ids or n > 1):
        sep = _separation(log)
        if np.isfinite(sep).any():
            k, q = np.unravel_index(np.nanargmin(sep), sep.shape)
            _disc(ax, log.pos[k, q], float(log.robot_radius[q]), "black", ls="--",
                  label=f"closest approach {sep[k, q]:.2f} m (t={log.t[k]:.1f} s)")
            for j in range(len(log.track_ids)):
                if np.isfinite(log.track_pos[k, j, 0]):
                    _disc(ax, log.track_pos[k, j], float(log.track_radius[j]), _OBSTACLE, ls="--")
    ax.set_title(title)
    _legend_outside(ax)
    t = np.asarray(log.t, float)
    axv = fig.add_subplot(gs[1])
    if speeds is not None:
        for q, rid in enumerate(log.robot_ids):
            axv.plot(speeds[q][0], speeds[q][1], color=_color(q), lw=1.0, label=None if many else rid)
    elif len(t) > 1:
        tm, v = _speed(t, log.pos)
        for q, rid in enumerate(log.robot_ids):
            axv.plot(tm, v[:, q], color=_color(q), lw=1.0, label=None if many else rid)
    axv.set_ylabel("speed [m/s]")
    axv.grid(alpha=0.3)
    _legend_outside(axv)
    axs = fig.add_subplot(gs[2], sharex=axv)
    if n and (log.track_ids or n > 1):
        sep = _separation(log)
        for q, rid in enumerate(log.robot_ids):
            axs.plot(t, sep[:, q], color=_color(q), lw=1.0, label=None if many else rid)
        axs.axhline(0.0, color="black", lw=0.8, ls="--", label="contact")
    axs.set_ylabel("separation [m]")
    axs.set_xlabel("time [s]")
    axs.grid(alpha=0.3)
    _legend_outside(axs)
    return _png(fig)


def scenario_figure(sc: Any, res: Any) -> bytes:
    """A scenario run: map, anchors, trajectories, obstacles, closest approach; speed and separation
    against time below. ``sc``: `planning.scenario.Scenario`; ``res``: `planning.simulate.ScenarioResult`."""
    plt = _plt()
    title = f"{res.name} [{res.mode}] {'OK' if res.success else 'FAILED'}"
    g = sc.grid
    occ = g.occupied if g.unknown is None else (g.occupied | g.unknown)
    return _run_figure(plt, title, (occ, g.resolution, g.origin), res.log, res.log.paths,
                       [(r.start, r.goal) for r in sc.robots])


def replay_figure(rec: Any, *, title: str = "") -> bytes:
    """A recording (`clients.recording.Recording`) redrawn: map, robots' trajectories and paths,
    obstacles; speed and separation against time."""
    from clients.recording.channels import grid_from_message
    from clients.recording.reader import rebuild

    plt = _plt()
    built = rebuild(rec)
    if built is None:
        raise InvalidRequest("--png: the recording has no /lodestar/map or /lodestar/robots to draw")
    sc, log = built
    paths = []
    for rid in log.robot_ids:
        msgs = rec.messages.get(f"/lodestar/path/{rid}")
        pts = [[p["position"]["x"], p["position"]["y"]] for p in msgs[-1][1]["poses"]] if msgs else []
        paths.append(np.asarray(pts, float).reshape(-1, 2))
    occ, res, origin = grid_from_message(rec.messages["/lodestar/map"][-1][1])
    t0 = rec.messages["/lodestar/robots"][0][0]
    speeds = []
    for rid in log.robot_ids:
        # speed from each pose's own stamp (the sender's clock), not from the scenes' hold-last samples
        msgs = rec.messages.get(f"/lodestar/pose/{rid}", [])
        stamp = np.asarray([m["timestamp"]["sec"] + 1e-9 * m["timestamp"]["nsec"] for _, m in msgs], float)
        xy = np.asarray([[m["pose"]["position"]["x"], m["pose"]["position"]["y"]] for _, m in msgs],
                        float).reshape(-1, 1, 2)
        if len(stamp) > 1:
            tm, v = _speed(stamp, xy)
            tm = tm - stamp[0] + (msgs[0][0] - t0) / 1e9     # on the recording's time axis
            speeds.append((tm, v[:, 0]))
        else:
            speeds.append((np.zeros(0), np.zeros(0)))
    return _run_figure(plt, title or "recording", (occ, res, origin), log, paths, None, speeds)


def table3_figure(rows: Sequence[dict[str, Any]]) -> bytes:
    """Table 3 per speed pair and mode: response time and avoidance distance (layer off), the paper's
    figures as black marks, collisions hatched."""
    plt = _plt()
    pairs = [r for r in dict.fromkeys(x["scenario"] for x in rows) if r.startswith(("table3-", "trap-",
                                                                                  "ratio-", "beyond"))]
    modes = list(dict.fromkeys(x["mode"] for x in rows))
    by = {(x["scenario"], x["mode"]): x for x in rows if not x["safety"]}
    fig, axes = plt.subplots(2, 1, figsize=(max(8, 0.9 * len(pairs) + 3), 7), sharex=True)
    width = 0.8 / max(len(modes), 1)
    xs = np.arange(len(pairs))
    for ax, key, paper_key, label in ((axes[0], "response_time", "paper_response", "response time [s]"),
                                      (axes[1], "avoidance_distance", "paper_avoidance",
                                       "avoidance distance [m]")):
        for m, mode in enumerate(modes):
            vals = [by.get((p, mode), {}).get(key) for p in pairs]
            hit = [bool(by.get((p, mode), {}).get("collided")) for p in pairs]
            y = np.asarray([np.nan if v is None else v for v in vals], float)
            bars = ax.bar(xs + (m - (len(modes) - 1) / 2) * width, np.nan_to_num(y), width, color=_color(m),
                          label=mode)
            for b, h in zip(bars, hit, strict=True):
                if h:
                    b.set_hatch("//")
                    b.set_edgecolor("black")
            paper = [by.get((p, mode), {}).get(paper_key) for p in pairs]
            px = [xs[k] + (m - (len(modes) - 1) / 2) * width for k, v in enumerate(paper) if v is not None]
            ax.plot(px, [v for v in paper if v is not None], "k_", ms=14, mew=2,
                    label="paper" if m == 0 and px else None)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_title("Table 3 per speed pair and mode, safety layer off (hatched: collided)")
    axes[1].set_xticks(xs)
    axes[1].set_xticklabels(pairs, rotation=35, ha="right", fontsize=8)
    _legend_outside(axes[0])
    return _png(fig)


def bench_figure(title: str, series: dict[str, tuple[Sequence[float], Sequence[float]]], *, xlabel: str,
                 ylabel: str, logx: bool = False, logy: bool = False) -> bytes:
    """A benchmark's curves: ``series`` maps a label to ``(x, y)``; log axes on request."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.8))
    for k, (label, (x, y)) in enumerate(series.items()):
        order = np.argsort(np.asarray(x, float))
        ax.plot(np.asarray(x, float)[order], np.asarray(y, float)[order], "o-", color=_color(k), label=label)
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    _legend_outside(ax)
    return _png(fig)
