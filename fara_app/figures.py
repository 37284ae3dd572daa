"""The paper's Figures 4–8 from the saved traces of a reproduction (matplotlib, no screen).

matplotlib (the repro extra) is imported by the drawing functions only, so that a
reproduction without figures, and this module's names (``FIGURE_FILES``), need none.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fara_gym.experiments.io import atomic_write


def _pyplot():
    """matplotlib's pyplot on the Agg backend (no screen)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt

COLORS = {"A1": "tab:blue", "A2": "tab:green", "A3": "tab:purple", "A4": "tab:red",
          "observer1": "tab:blue", "observer2": "tab:green", "observer3": "tab:red"}
JOINTS = ("joint 1", "joint 2", "joint 3")


FIGURE_FILES = ("fig4_observers.png", "fig5_tracking.png", "fig6_sliding.png", "fig7_errors.png",
                "fig8_gains_torques.png")
# The traces draw_all was given (name -> arrays): the reproduction passes the traces it
# verified against its run records, so that the figures show the runs of the tables.
_GIVEN: dict[str, dict] | None = None


def _load(out: Path, name: str) -> dict | None:
    if _GIVEN is not None:
        return _GIVEN.get(name)
    path = out / "runs" / f"{name}.npz"
    return dict(np.load(path)) if path.is_file() else None


def _load_all(out: Path, names: list[str], needs: str | None = None) -> dict[str, dict]:
    """The saved traces of ``names`` that exist (and hold ``needs``, if given)."""
    traces = {n: _load(out, n) for n in names}
    return {n: t for n, t in traces.items() if t is not None and (needs is None or needs in t)}


def _save(fig, path: Path) -> str:
    # Fixed margins in inches (labels and titles of these layouts fit in them) instead of
    # tight_layout, which measured every text's extent and cost a third of the drawing.
    width, height = fig.get_size_inches()
    fig.subplots_adjust(left=0.8 / width, right=1.0 - 0.3 / width, bottom=0.55 / height,
                        top=1.0 - 0.35 / height, wspace=0.28, hspace=0.32)
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110), binary=True)
    _pyplot().close(fig)
    return path.name


def fig_observers(out: Path) -> str | None:
    tr = _load(out, "example1")
    if tr is None:
        return None
    t = tr["t"][: len(tr["d"])]
    fig, ax = _pyplot().subplots(2, 3, figsize=(13, 6.5), sharex=True)
    for j in range(3):
        ax[0, j].plot(t, tr["d"][:, j], "k", lw=2.0, label="true D")
        for o in ("observer1", "observer2", "observer3"):
            # estimate of step k describes step k−1
            est = tr[f"d_hat_{o}"][:, j]
            ax[0, j].plot(t[:-1], est[1:], color=COLORS[o], lw=0.9, label=o)
            ax[1, j].plot(t[:-1], est[1:] - tr["d"][:-1, j], color=COLORS[o], lw=0.9, label=o)
        ax[0, j].set_title(f"(a) {JOINTS[j]}: lumped disturbance")
        ax[1, j].set_title(f"(b) {JOINTS[j]}: estimation error")
        ax[0, j].set_ylabel("D [rad/s²]")
        ax[1, j].set_ylabel("D̂ − D [rad/s²]")
        ax[1, j].set_xlabel("time [s]")
        ax[1, j].set_ylim(-10, 10)
    ax[0, 0].legend(fontsize=8)
    return _save(fig, out / "fig4_observers.png")


def fig_tracking(out: Path, methods: list[str]) -> str | None:
    traces = _load_all(out, methods)
    if not traces:
        return None
    fig, ax = _pyplot().subplots(2, 3, figsize=(13, 6.5), sharex=True)
    ref = next(iter(traces.values()))
    for j in range(3):
        ax[0, j].plot(ref["t"], ref["q_ref"][:, j], "k--", lw=1.5, label="reference")
        ax[1, j].plot(ref["t"], ref["tool_ref"][:, j], "k--", lw=1.5, label="reference")
        for m, tr in traces.items():
            ax[0, j].plot(tr["t"], tr["q"][:, j], color=COLORS.get(m[:2]), lw=0.9, label=m)
            ax[1, j].plot(tr["t"], tr["tool"][:, j], color=COLORS.get(m[:2]), lw=0.9, label=m)
        ax[0, j].set_title(f"{JOINTS[j]} position")
        ax[0, j].set_ylabel("q [rad]")
        ax[1, j].set_title(f"tool {'xyz'[j]}")
        ax[1, j].set_ylabel(f"{'xyz'[j]} [m]")
        ax[1, j].set_xlabel("time [s]")
    ax[0, 0].legend(fontsize=8)
    return _save(fig, out / "fig5_tracking.png")


def fig_sliding(out: Path, methods: list[str]) -> str | None:
    traces = _load_all(out, methods, needs="s")
    if not traces:
        return None
    fig, ax = _pyplot().subplots(1, 3, figsize=(13, 3.8))
    for j in range(3):
        for m, tr in traces.items():
            ax[j].plot(tr["t"][: len(tr["s"])], tr["s"][:, j], color=COLORS.get(m[:2]), lw=0.9, label=m)
        ax[j].set_title(f"{JOINTS[j]} sliding variable (each method's own s)")
        ax[j].set_xlabel("time [s]")
        ax[j].set_ylabel("s [rad/s] (A4, A2: rad)")
        ax[j].set_xlim(0, 3)
    ax[0].legend(fontsize=8)
    return _save(fig, out / "fig6_sliding.png")


def _two_rows_per_joint(out: Path, methods: list[str], file: str, draw, titles: tuple[str, str],
                        ylabels: tuple[str, str], legend_rows: tuple[int, ...] = (0,)) -> str | None:
    """Figures 7 and 8: a 2 × 3 grid (two views of each joint) with every method's trace.

    ``draw(top, bottom, j, trace, colour, label)`` draws one method on joint j's two panels;
    ``titles`` are per row, with ``{joint}`` filled in.
    """
    traces = _load_all(out, methods)
    if not traces:
        return None
    fig, ax = _pyplot().subplots(2, 3, figsize=(13, 6.5))
    for j in range(3):
        for m, tr in traces.items():
            draw(ax[0, j], ax[1, j], j, tr, COLORS.get(m[:2]), m)
        for row in (0, 1):
            ax[row, j].set_title(titles[row].format(joint=JOINTS[j]))
            ax[row, j].set_ylabel(ylabels[row])
            ax[row, j].set_xlabel("time [s]")
    for row in legend_rows:
        ax[row, 0].legend(fontsize=8)
    return _save(fig, out / file)


def fig_errors(out: Path, methods: list[str]) -> str | None:
    def draw(top, bottom, j, tr, c, m):
        top.plot(tr["t"], tr["e"][:, j], color=c, lw=0.9, label=m)
        top.set_xlim(0, 3)
        late = tr["t"] >= 1.0
        bottom.semilogy(tr["t"][late], np.abs(tr["e"][late, j]) + 1e-12, color=c, lw=0.6, label=m)

    return _two_rows_per_joint(out, methods, "fig7_errors.png", draw,
                               ("{joint} tracking error", "{joint} |e1| after 1 s (log)"),
                               ("e1 [rad]", "|e1| [rad]"))


def fig_gains_torques(out: Path, methods: list[str]) -> str | None:
    def draw(top, bottom, j, tr, c, m):
        if "gain" in tr:
            top.plot(tr["t"][: len(tr["gain"])], tr["gain"][:, j], color=c, lw=1.0, label=m)
        bottom.plot(tr["t"][: len(tr["u"])], tr["u"][:, j], color=c, lw=0.5, label=m)

    return _two_rows_per_joint(out, methods, "fig8_gains_torques.png", draw,
                               ("(a) {joint} adaptive switching gain", "(b) {joint} torque (every 10th step)"),
                               ("gain [rad/s²]", "τ [N·m]"), legend_rows=(0, 1))


def figure_runs(names: list[str]) -> dict[str, tuple[str, ...]]:
    """The figures a reproduction of the runs ``names`` draws, in FIGURE_FILES order, each
    with the runs it reads (so that a figure can be drawn as soon as those are finished)."""
    methods = tuple(n for n in ("A1", "A2", "A3", "A4") if n in names)
    out: dict[str, tuple[str, ...]] = {}
    if "example1" in names:
        out["fig4_observers.png"] = ("example1",)
    if methods:
        out.update({f: methods for f in FIGURE_FILES[1:4]})
        out["fig8_gains_torques.png"] = tuple(m for m in methods if m in ("A3", "A4")) or methods
    return out


def draw_one(out: Path, figure: str, traces: dict[str, dict]) -> str | None:
    """Draw the figure named ``figure`` (one of FIGURE_FILES) from ``traces`` (name ->
    arrays, the runs ``figure_runs`` lists for it); return its file name, or None."""
    global _GIVEN
    _GIVEN = traces
    try:
        methods = [n for n in ("A1", "A2", "A3", "A4") if n in traces]
        if figure == "fig4_observers.png":
            return fig_observers(out)
        draw = {"fig5_tracking.png": fig_tracking, "fig6_sliding.png": fig_sliding,
                "fig7_errors.png": fig_errors, "fig8_gains_torques.png": fig_gains_torques}[figure]
        return draw(out, methods)
    finally:
        _GIVEN = None


def draw_all(out: Path, names: list[str], traces: dict[str, dict] | None = None) -> list[str]:
    """Draw every figure whose runs exist; return the file names written. ``traces``
    (name -> arrays): draw these instead of reading ``out/runs/*.npz``."""
    if traces is None:
        traces = {n: t for n in names if (t := _load(out, n)) is not None}
    drawn = [draw_one(out, fig, {r: traces[r] for r in needs if r in traces})
             for fig, needs in figure_runs(names).items()]
    return [d for d in drawn if d]
