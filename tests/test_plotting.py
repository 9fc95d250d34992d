"""Figures people read without the code: what each one names, and no text on top of another."""

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.legend import Legend

import magman
from magman import plotting as P
from magman.coilfield import coil_positions
from magman.surface import design_surface

TICKS = 270  # 1 s at 270 Hz


@pytest.fixture(scope="module")
def run():
    sc = magman.builtin_scenario("natural_oscillation").replace(duration_s=TICKS / 270.0)
    return magman.simulate(sc)


@pytest.fixture(scope="module")
def steady_run():
    """A run whose metrics have a steady time (the demo reaches it at about 5 s)."""
    sc = magman.builtin_scenario("natural_oscillation").replace(duration_s=9.0)
    r = magman.simulate(sc)
    assert r.metrics().time_to_steady_s is not None
    return r


def _texts(fig):
    """The texts the renderer actually draws (not hidden or off-axis ticks), with their boxes."""
    canvas = FigureCanvasAgg(fig)
    renderer = canvas.get_renderer()
    drawn = {}
    draw_text = renderer.draw_text

    def record(gc, x, y, s, prop, angle, ismath=False, mtext=None):
        if mtext is not None and s.strip():
            drawn[id(mtext)] = mtext
        return draw_text(gc, x, y, s, prop, angle, ismath=ismath, mtext=mtext)

    renderer.draw_text = record
    fig.draw(renderer)
    return [(t.get_text(), t.get_window_extent(renderer)) for t in drawn.values()]


def _overlaps(fig):
    """Pairs of texts whose boxes intersect by more than a pixel."""
    boxes = _texts(fig)
    bad = []
    for i, (a, ba) in enumerate(boxes):
        for b, bb in boxes[i + 1:]:
            w = min(ba.x1, bb.x1) - max(ba.x0, bb.x0)
            h = min(ba.y1, bb.y1) - max(ba.y0, bb.y0)
            if w > 1 and h > 1:
                bad.append((a, b))
    return bad


def _legend_labels(fig):
    return [t.get_text() for leg in fig.findobj(Legend) for t in leg.get_texts()]


def test_no_text_overlaps_another_in_any_figure(steady_run):
    figs = {"surface_design": P.surface_design_figure(design_surface())}
    for name in ("top_view", "time_series", "phase_portrait", "activations", "estimate"):
        figs[name] = getattr(P, f"{name}_figure")(steady_run)
    for name, fig in figs.items():
        assert _overlaps(fig) == [], name


def test_time_series_names_truth_measurement_band_and_steady(steady_run):
    fig = P.time_series_figure(steady_run)
    labels = _legend_labels(fig)
    t_s = steady_run.metrics().time_to_steady_s
    assert "true position" in labels
    assert any(s.startswith("camera measurement (45 Hz") for s in labels)
    assert any("< 5 mm" in s for s in labels)  # the green band is explained
    assert f"steady from t = {t_s:.2f} s" in labels
    ax_x = fig.axes[0]
    truth, meas = ax_x.lines[0], ax_x.lines[1]
    # the measurement is drawn after (on top of) the truth, thinner and opaque
    assert meas.get_zorder() >= truth.get_zorder() and meas.get_linewidth() < truth.get_linewidth()
    assert (meas.get_alpha() or 1.0) == 1.0 and truth.get_alpha() < 0.5


def test_top_view_labels_both_circles_and_the_start_marker(run):
    fig = P.top_view_figure(run)
    labels = _legend_labels(fig)
    assert "edge of the flat region (R = 53 mm)" in labels
    assert "edge of the bowl (103 mm)" in labels
    legend = fig.legends[0]
    start = legend.legend_handles[labels.index("start")]
    drawn = [ln for ln in fig.axes[0].lines if ln.get_marker() == "o"][0]
    # the legend's start marker is the marker drawn at the first position
    assert start.get_marker() == drawn.get_marker() == "o"
    assert np.allclose(drawn.get_xydata()[0], run.positions[0, 0, :2] * 1e3)


def test_activations_draw_each_coil_at_its_position_with_mA(run):
    fig = P.activations_figure(run)
    ax_map, ax_time = fig.axes[0], fig.axes[1]
    coils = run.scenario.platform.coils
    xy = coil_positions(coils) * 1e3
    numbers = {int(t.get_text()): t.get_position() for t in ax_map.texts}
    assert sorted(numbers) == list(range(coils.n_coils))
    for k, (x, y) in numbers.items():  # each number sits inside its own coil's square
        assert abs(x - xy[k, 0]) < coils.pitch_m * 1e3 / 2
        assert abs(y - xy[k, 1]) < coils.pitch_m * 1e3 / 2
    # the secondary axis maps u = 1 to i_max = 420 mA
    sec = [c for c in ax_time.child_axes][0]
    assert "mA" in sec.get_ylabel()
    fwd = sec._functions[0]
    assert fwd(1.0) == pytest.approx(coils.i_max_a * 1e3) == pytest.approx(420.0)
    assert any("420 mA" in s for s in _legend_labels(fig) + [ax_map.get_legend().texts[0]
                                                             .get_text()])


def test_estimate_panels_say_what_they_show(run):
    fig = P.estimate_figure(run)
    top, bottom = (ax.get_title() for ax in fig.axes)
    assert top == "ball 1: x over the last 1.0 s"  # the run is 1 s long
    assert "whole run" in bottom and "last" not in bottom


def test_parallel_drawing_writes_the_same_files(run, tmp_path):
    one = P.plot_simulation(run, tmp_path / "one", workers=1)
    two = P.plot_simulation(run, tmp_path / "two", workers=2)
    assert [p.split("/")[-1] for p in one] == [p.split("/")[-1] for p in two] == [
        "top_view.png", "time_series.png", "phase_portrait.png", "activations.png",
        "estimate.png"]
    for a, b in zip(one, two, strict=True):
        assert open(a, "rb").read() == open(b, "rb").read(), a


_WORKERS_SCRIPT = r"""
import sys
import magman
from magman.figure_workers import start_figure_workers
workers = start_figure_workers()
assert workers is not None
sc = magman.builtin_scenario(sys.argv[1]).replace(duration_s=float(sys.argv[2]))
r = magman.simulate(sc)
workers.submit(r, sys.argv[3])
planned = workers.paths()
got = workers.wait()
assert got == planned, (got, planned)
assert "matplotlib" not in sys.modules  # the drawing stayed in the workers
print("\n".join(got))
"""


@pytest.mark.parametrize("name", ["natural_oscillation", "two_ball_sync"])
def test_figure_workers_write_plot_simulations_bytes(name, tmp_path):
    """Warm workers started before the run (the demo's way) write plot_simulation's files,
    byte for byte, and the caller's process never imports matplotlib."""
    import subprocess
    import sys

    duration = TICKS / 270.0
    out = subprocess.run([sys.executable, "-c", _WORKERS_SCRIPT, name, str(duration),
                          str(tmp_path / "workers")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    got = out.stdout.split()
    sc = magman.builtin_scenario(name).replace(duration_s=duration)
    want = P.plot_simulation(magman.simulate(sc), tmp_path / "direct", workers=1)
    assert [p.split("/")[-1] for p in got] == [p.split("/")[-1] for p in want]
    for a, b in zip(got, want, strict=True):
        assert open(a, "rb").read() == open(b, "rb").read(), a


class _Unplottable:
    """Enough of a result to be handed over, not enough to be drawn."""

    positions = np.zeros((3, 1, 3))

    def metrics(self):
        return None


def test_figure_workers_report_a_drawing_failure_and_close_without_a_job(tmp_path):
    from magman.figure_workers import FigureWorkers

    FigureWorkers().close()  # no job: the workers end at once
    w = FigureWorkers()
    w.submit(_Unplottable(), tmp_path)
    with pytest.raises(RuntimeError, match="AttributeError"):
        w.wait()
