"""The project's plots are legible (issue 32): drawn through the real plotting functions, then the
matplotlib Figure is inspected: ids on the transition-table axes, every label inside the figure,
no tick labels running together, a legend wherever a panel has several curves, integer ticks for
integer settings, more than two ticks on the monitor's level axis."""

from __future__ import annotations

import csv
import itertools
from pathlib import Path

import numpy as np
import pytest

from hhmm_gym.figures import plt

CMU_NAMES = [
    "JumpJack",
    "Twist",
    "ArmCircle",
    "ToeTouchOneHand",
    "Squat",
    "KneeRaise",
    "Twist",
    "JumpJack",
    "KneeRaise",
    "JumpJack",
    "Jog",
    "KneeRaise",
    "Jog",
    "Jog",
    "ArmCircle",
]  # fmt: skip  (the states of a CMU learn run: names repeat)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def drawn(fig):
    fig.canvas.draw()
    return fig.canvas.get_renderer()


def visible_ticklabels(axis) -> list:
    """The tick labels ``axis`` draws: inside its view, visible, not empty (both sides)."""
    lo, hi = sorted(axis.get_view_interval())
    eps = 1e-6 * max(hi - lo, 1e-12)
    out = []
    for tick in axis.get_major_ticks():
        if not lo - eps <= tick.get_loc() <= hi + eps:
            continue
        out += [t for t in (tick.label1, tick.label2) if t.get_visible() and t.get_text()]
    return out


def texts(fig) -> list:
    """Every title, axis label, visible tick label and legend text of every axes of ``fig``."""
    out = []
    for ax in fig.axes:
        out += [t for t in (ax.title, ax._left_title, ax._right_title) if t.get_text()]
        out += [a.label for a in (ax.xaxis, ax.yaxis) if a.label.get_visible() and a.label.get_text()]
        out += visible_ticklabels(ax.xaxis) + visible_ticklabels(ax.yaxis)
        if ax.get_legend() is not None:
            out += [t for t in ax.get_legend().get_texts() if t.get_text()]
    return out


def assert_inside(fig) -> None:
    """No title, label, tick label or legend text is cut by the figure's edge."""
    r = drawn(fig)
    box = fig.bbox
    for t in texts(fig):
        e = t.get_window_extent(r)
        assert e.x0 >= box.x0 - 1 and e.y0 >= box.y0 - 1 and e.x1 <= box.x1 + 1 and e.y1 <= box.y1 + 1, (
            f"{t.get_text()!r} at {e} is cut by the figure {box}"
        )


def assert_apart(labels, renderer, what: str) -> None:
    """No two of ``labels`` overlap (one pixel of slack)."""
    boxes = [(t.get_text(), t.get_window_extent(renderer)) for t in labels]
    for (a, ea), (b, eb) in itertools.combinations(boxes, 2):
        w = min(ea.x1, eb.x1) - max(ea.x0, eb.x0)
        h = min(ea.y1, eb.y1) - max(ea.y0, eb.y0)
        assert w <= 1 or h <= 1, f"{what}: {a!r} and {b!r} overlap"


# ---------------------------------------------------------------- transition tables
def test_table_axes_name_each_state_with_its_primitive_id(tmp_path):
    from hhmm_gym.upper import plot_table
    from hhmm_gym.upper.tables import table_figure

    N = len(CMU_NAMES)
    A = np.full((N, N), 1.0 / N)
    trained = np.arange(N) % 3 != 1
    fig = table_figure(A, CMU_NAMES, trained, title="after sequence 18")
    ax = fig.axes[0]
    xs = [t.get_text() for t in ax.get_xticklabels()]
    ys = [t.get_text() for t in ax.get_yticklabels()]
    assert xs == ys
    assert len(set(ys)) == N, "rows that share a name must still be told apart"
    assert ys[3] == "P3 ToeTouchOneHand" and ys[9] == "P9 JumpJack" and ys[13] == "P13 Jog"
    assert ax.get_xlabel() == "to" and ax.get_ylabel() == "from"
    assert_inside(fig)
    assert_apart(visible_ticklabels(ax.yaxis), drawn(fig), "table rows")
    assert plot_table(A, CMU_NAMES, tmp_path / "t.png", trained, title="x").stat().st_size > 0


def test_table_after_a_merge_shows_the_ids_the_rows_are_now():
    from hhmm_gym.upper.tables import axis_labels, table_figure

    ids = [0, 1, 1, 2]  # rows 1 and 2 of an earlier table were merged into primitive 1
    fig = table_figure(np.eye(4), ["Jog", "Squat", "Squat", "Twist"], ids=ids)
    assert [t.get_text() for t in fig.axes[0].get_yticklabels()] == [
        "P0 Jog",
        "P1 Squat",
        "P1 Squat",
        "P2 Twist",
    ]
    assert axis_labels(["P3", "P4:Jog"], [3, 4]) == ["P3", "P4 Jog"]  # names that carry the id already
    with pytest.raises(ValueError):
        axis_labels(["a", "b"], [0])


def test_table_of_25_primitives_is_legible():
    from hhmm_gym.upper.tables import table_figure

    N = 25
    names = [CMU_NAMES[i % len(CMU_NAMES)] for i in range(N)]
    A = np.random.default_rng(0).dirichlet(np.ones(N), size=N)
    fig = table_figure(A, names, np.arange(N) % 4 != 0, title="after sequence 25")
    r = drawn(fig)
    assert_inside(fig)
    assert_apart(visible_ticklabels(fig.axes[0].yaxis), r, "rows")
    # each cell is big enough for its value: the value texts do not overlap
    cells = [t for t in fig.axes[0].texts if t.get_text()]
    assert len(cells) == N * N
    assert_apart(cells[: 2 * N], r, "cell values")


def test_learn_report_passes_the_primitive_ids_of_each_table(tmp_path, monkeypatch):
    """``hhmm-gym learn``'s table PNGs: the ids come from the learner's tables (after merges too)."""
    from types import SimpleNamespace

    import agents.commands.learn_report as lr

    seen = []

    class Stop(Exception):
        pass

    def spy(transmat, names, path, trained=None, title="", ids=None):
        seen.append((list(names), ids))
        if len(seen) == 2:
            raise Stop  # the tables are all this test needs
        return path

    monkeypatch.setattr(lr, "plot_table", spy)
    learner = SimpleNamespace(library=None, tables=[{"ids": [0, 1]}, {"ids": [0, 2, 2]}])
    rep = {
        "primitives": ["P0:Jog", "P1:Squat", "P2:Twist"],
        "tables": [
            {"transmat": np.eye(2).tolist(), "states": ["Jog", "Squat"], "trained": [True, True]},
            {"transmat": np.eye(3).tolist(), "states": ["Jog", "Twist", "Twist"], "trained": [True] * 3},
        ],
    }
    with pytest.raises(Stop):
        lr.write_report_files(learner, SimpleNamespace(rate=30.0), rep, tmp_path, video=False)
    assert seen == [(["Jog", "Squat"], [0, 1]), (["Jog", "Twist", "Twist"], [0, 2, 2])]


# ---------------------------------------------------------------- bigrams
def generation_result(n: int):
    from hhmm_gym.evaluation.plots import LABELS
    from hhmm_gym.evaluation.report import GenerationResult

    rng = np.random.default_rng(n)
    names = [f"P{i}:{CMU_NAMES[i % len(CMU_NAMES)]}" for i in range(n)]
    bigrams = {k: rng.poisson(2.0, size=(n, n)).astype(float) for k in LABELS}
    gens = {k: {"bigram_tv": float(rng.random())} for k in LABELS if k != "observed"}
    return GenerationResult(report={"sequences": {"generators": gens}}, bigrams=bigrams, names=names)


@pytest.mark.parametrize("n", [15, 25])
def test_bigrams_are_legible(n, tmp_path):
    from hhmm_gym.evaluation.plots import bigrams_figure, plot_bigrams

    res = generation_result(n)
    fig = bigrams_figure(res)
    r = drawn(fig)
    panels = [ax for ax in fig.axes if ax.get_images()]
    assert len(panels) == 6
    # every two-line title whole, every "next" and "current" label present, all inside the figure
    assert all("\n" in ax.get_title() for ax in panels[1:])
    shown = [t.get_text() for t in texts(fig)]
    assert shown.count("next") == 3 and shown.count("current") == 2  # one a column, one a row
    assert_inside(fig)
    # the names are on the axes (ids included) and do not run together; no text overlaps another
    named = [t.get_text() for ax in panels for t in visible_ticklabels(ax.yaxis)]
    assert f"P{n - 1} {CMU_NAMES[(n - 1) % len(CMU_NAMES)]}" in named
    for ax in panels:
        for axis in (ax.xaxis, ax.yaxis):
            labels = visible_ticklabels(axis)
            assert len(labels) in (0, n)
            assert all(t.get_fontsize() >= 6.5 for t in labels)
    assert_apart(texts(fig), r, "bigram figure")
    assert plot_bigrams(res, tmp_path / "bigrams.png").stat().st_size > 0


# ---------------------------------------------------------------- curve.csv
def curve_columns(steps: np.ndarray, body: bool = True) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    col = {
        "steps": steps.astype(float),
        "mean_joint_error": rng.uniform(0.01, 0.03, len(steps)),
        "normalised_episode_length": rng.uniform(0.9, 1.0, len(steps)),
        "normalised_return": rng.uniform(0.7, 0.9, len(steps)),
    }
    if body:
        col["body_error_cm"] = rng.uniform(1.5, 3.5, len(steps))
        col["looks_right"] = rng.uniform(0.6, 1.0, len(steps))
    return col


@pytest.mark.parametrize(
    "steps",
    [
        np.arange(25_000, 200_001, 25_000),
        np.arange(50_000, 1_200_001, 50_000),
        np.arange(1, 9) * 12_345,
        np.array([128, 256]),
    ],
)
def test_curve_is_readable(steps):
    from agents.tracking.training import curve_figure

    fig = curve_figure(curve_columns(steps))
    r = drawn(fig)
    panels = [ax for ax in fig.axes if ax.get_xlabel() == "env steps"]
    assert len(panels) == 3
    for ax in panels:
        labels = visible_ticklabels(ax.xaxis)
        assert len(labels) >= 3
        assert_apart(labels, r, "curve x ticks")
    # every panel with several curves (a twin's included) has a legend naming each of them
    for ax in panels:
        lines = [ln for a in fig.axes if a.bbox.bounds == ax.bbox.bounds for ln in a.get_lines()]
        if len(lines) > 1:
            legends = [a.get_legend() for a in fig.axes if a.bbox.bounds == ax.bbox.bounds and a.get_legend()]
            assert legends, (
                f"panel {ax.get_title() or ax.get_ylabel()!r} has {len(lines)} curves and no legend"
            )
            named = {t.get_text() for leg in legends for t in leg.get_texts()}
            assert {ln.get_label() for ln in lines} <= named
    assert_inside(fig)
    assert_apart(texts(fig), r, "curve figure")


def test_plot_curve_writes_the_png_from_a_curve_csv(tmp_path):
    from agents.tracking import plot_curve

    col = curve_columns(np.arange(25_000, 200_001, 25_000))
    with open(tmp_path / "curve.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(list(col))
        w.writerows(np.column_stack(list(col.values())).tolist())
    png = plot_curve(tmp_path / "curve.csv", tmp_path / "curve.png")
    assert png == tmp_path / "curve.png" and png.stat().st_size > 0


# ---------------------------------------------------------------- monitor.png
def reports(levels: list[float]):
    from hhmm_gym.monitor import MonitorReport

    out, t = [], 0
    for k, lvl in enumerate(levels):
        flags = ["unusual execution: slower"] if lvl > 1 else []
        out.append(
            MonitorReport(
                start=t, end=t + 60, frame=t + 60, primitive=k % 3, nearest=k % 3, level=lvl, flags=flags
            )
        )
        t += 60
    out.append(MonitorReport(start=t, end=t + 30, frame=t + 30, primitive=None, nearest=None, idle=True))
    return out


@pytest.mark.parametrize("top", [0.6, 1.4, 8.0, 300.0])
def test_monitor_level_axis_has_readable_ticks(top, tmp_path):
    from agents.commands.monitor import plot_scores, scores_figure

    levels = list(np.linspace(0.1, top, 12))
    fig = scores_figure(reports(levels), 30.0, spans=[("injected", 100, 200)])
    r = drawn(fig)
    ax = fig.axes[0]
    labels = visible_ticklabels(ax.yaxis)
    values = [float(t.get_text()) for t in labels]  # plain numbers, no 10^0
    assert len(values) > 2
    assert 0.0 in values and 1.0 in values and any(0 < v < 1 for v in values)
    if top > 3:
        assert any(v > 1 for v in values)
    assert ax.get_ylim()[1] >= max(levels)
    assert_apart(labels, r, "monitor y ticks")
    assert ax.get_legend() is not None
    assert_inside(fig)
    assert plot_scores(reports(levels), 30.0, tmp_path / "monitor.png").stat().st_size > 0


# ---------------------------------------------------------------- sweep.png
def sweep_rows() -> list[dict]:
    rows = []
    for m, t, b in itertools.product((3, 4, 6), (0.4, 0.5), (True, False)):
        rows.append(
            {
                "library.min_exemplars": m,
                "library.tightness": t,
                "segmenter.flag": b,
                "n_primitives": m - 1,
                "final_strict_many_to_one_accuracy": 0.1 * m + t,
            }
        )
    return rows


def test_sweep_integer_setting_gets_integer_ticks():
    from agents.commands.sweep import sweep_figure

    keys = ["library.min_exemplars", "library.tightness", "segmenter.flag"]
    fig = sweep_figure(sweep_rows(), keys, "final_strict_many_to_one_accuracy")
    drawn(fig)
    by_label = {ax.get_xlabel(): ax for ax in fig.axes if ax.get_xlabel()}
    ints = [t.get_loc() for t in by_label["library.min_exemplars"].xaxis.get_major_ticks()]
    lo, hi = sorted(by_label["library.min_exemplars"].get_xlim())
    shown = [v for v in ints if lo <= v <= hi]
    assert shown == [3, 4, 6]
    assert [t.get_text() for t in visible_ticklabels(by_label["segmenter.flag"].xaxis)] == ["False", "True"]
    bar = next(ax for ax in fig.axes if ax.get_ylabel() == "primitives")
    assert all(float(v).is_integer() for v in bar.get_yticks() if bar.get_ylim()[0] <= v <= bar.get_ylim()[1])
    assert_inside(fig)


def test_sweep_many_integer_values_and_the_written_png(tmp_path):
    from agents.commands.sweep import sweep_figure, write_results

    rows = [
        {"library.min_exemplars": m, "n_primitives": 2.5, "final_strict_many_to_one_accuracy": 1.0 / m}
        for m in range(2, 40, 3)
    ]
    fig = sweep_figure(rows, ["library.min_exemplars"], "final_strict_many_to_one_accuracy")
    drawn(fig)
    ax = fig.axes[0]
    lo, hi = sorted(ax.get_xlim())
    shown = [v for v in ax.get_xticks() if lo <= v <= hi]
    assert len(shown) >= 3 and all(float(v).is_integer() for v in shown)
    for r in rows:  # write_results needs every score column
        r.update({k: 0.0 for k in ("strict_many_to_one_accuracy", "many_to_one_accuracy", "hamming")})
    paths = write_results(rows, ["library.min_exemplars"], "final_strict_many_to_one_accuracy", tmp_path, {})
    assert Path(tmp_path / "sweep.png") in paths and (tmp_path / "sweep.png").stat().st_size > 0
