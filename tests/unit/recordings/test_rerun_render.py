"""The default view of each mode as a person sees it: real recordings of a CCL run, a sweep, a
DSI run and a living fleet, converted and rendered in the real viewer, headless.

The recordings: `recordings/golden/ccl_small` and `dsi_small`, and three small runs kept in
tests/data:

    fleet up scenarios/faults.toml --out F            # -> view_faults.mcap (a CCL run whose
                                                      #    teachers 2 and 3 fail)
    fleet up SWEEP.toml --out S                       # -> view_sweep.mcap: strategies rr and
                                                      #    entropy, n 1 and 3, scenario 2,
                                                      #    hidden 64, seed 3
    fleet up FLEET4.toml --out L                      # -> view_living.mcap: scenarios/fleet8
                                                      #    with 4 robots, 240 s, hidden 64
"""

from __future__ import annotations

import re

import pytest

pytest.importorskip("rerun")
from matplotlib import image  # noqa: E402

from recordings import rerun_layout as L  # noqa: E402
from recordings.rerun_convert import mcap_to_rrd  # noqa: E402
from recordings.rerun_render import missing_renderer, render_all  # noqa: E402
from recordings.rerun_view import FleetView  # noqa: E402
from tests.helpers.paths import DATA  # noqa: E402
from tests.helpers.rrd import rows  # noqa: E402
from tests.helpers.view import GOLDEN  # noqa: E402

RECORDINGS = {"ccl": GOLDEN / "ccl_small.mcap", "faults": DATA / "view_faults.mcap",
              "sweep": DATA / "view_sweep.mcap", "dsi": GOLDEN / "dsi_small.mcap",
              "living": DATA / "view_living.mcap"}
MODE = {"ccl": "ccl", "faults": "ccl", "sweep": "sweep", "dsi": "dsi", "living": "living"}
SHOWN = ("faults", "sweep", "dsi", "living")  # rendered: one recording of each mode
TIMELINE = {"ccl": L.STAGE, "sweep": L.STAGE, "dsi": L.STAGE, "living": L.VIRTUAL_TIME}


def _extent(ents, timeline):
    """The run's range on a timeline: first and last time any entity has data there."""
    ts = [r[timeline] for es in ents.values() for r in es if r.get(timeline) is not None]
    return min(ts), max(ts)


def _covers(ents, origin, timeline, lo, hi):
    """The series under `origin` span the run: some start at its start, some reach its end."""
    series = {p: [r[timeline] for r in es if r.get(timeline) is not None]
              for p, es in ents.items() if p.startswith(f"/{origin}/") or p == f"/{origin}"}
    series = {p: t for p, t in series.items() if t}
    assert series, f"no series under /{origin} on {timeline}"
    first = min(min(t) for t in series.values())
    last = max(max(t) for t in series.values())
    slack = 0.1 * (hi - lo)
    return first <= lo + slack and last >= hi - slack, (origin, first, last, lo, hi)


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    """Each recording converted as `fleet view` does (no viewer needed)."""
    tmp = tmp_path_factory.mktemp("render")
    return tmp, {name: mcap_to_rrd(src, tmp / f"{name}.rrd") for name, src in RECORDINGS.items()}


@pytest.fixture(scope="module")
def rendered(converted):
    """Each recording and an empty one of each mode rendered in one headless viewer."""
    why = missing_renderer()
    if why:
        pytest.skip(f"cannot render headless here: {why}")
    tmp, _ = converted
    jobs = []
    for mode in sorted(set(MODE.values())):  # the same views, no data: the ink baseline
        empty = FleetView(f"empty-{mode}", mode=mode, save=tmp / f"empty-{mode}.rrd")
        empty.rec.log("baseline", empty.rr.TextDocument("nothing in any view"), static=True)
        empty.close()
        jobs.append((tmp / f"empty-{mode}.rrd", tmp / f"empty-{mode}.png", None))
    jobs += [(tmp / f"{name}.rrd", tmp / f"{name}.png", tmp / f"{name}-views")
             for name in SHOWN]
    # Last, a CCL recording left open while a living fleet's opens beside it.
    together = len(jobs)
    jobs += [(tmp / "faults.rrd", tmp / "together-ccl.png", None),
             (tmp / "living.rrd", tmp / "together-living.png", None)]
    shots = render_all(jobs, keep_open=frozenset({together}))
    n = len(set(MODE.values()))
    empty_views = dict(zip(sorted(set(MODE.values())), shots[:n], strict=True))
    views = dict(zip(SHOWN, shots[n:together], strict=True))
    views["together"] = shots[together + 1]
    return tmp, empty_views, views


@pytest.mark.timeout(1200)  # ten headless renders: minutes on a loaded 2-core machine
@pytest.mark.parametrize("name", SHOWN)
def test_each_mode_renders_every_view_with_data(rendered, name):
    tmp, empty, views = rendered
    baseline = {v.name: v.ink for v in empty[MODE[name]]}
    got = views[name]
    assert image.imread(tmp / f"{name}.png").shape[:2] == (1000, 1600)
    assert {v.name for v in got} == set(baseline)  # the mode's own blueprint, every view
    for v in got:
        assert v.png is not None, f"{v.name}: no screenshot"
        assert not [r for r in v.reports if r.lower().startswith("error")], v.reports
        assert v.entities > 0 or v.view_class == "TextDocument", f"{v.name}: no data"
        # drawn, not an empty panel: clearly more ink than the same view without data
        assert v.ink > 1.3 * baseline[v.name] + 0.005, (v.name, v.ink, baseline[v.name])


@pytest.mark.parametrize("name", list(RECORDINGS))
def test_every_plot_spans_the_whole_run(converted, name):
    """Accuracy and bytes per stage (CCL, sweep, DSI) or over the whole virtual time (the
    living fleet), each series from where the run starts to where it ends."""
    tmp, _ = converted
    ents, timelines, _ = rows(tmp / f"{name}.rrd")
    tl = TIMELINE[MODE[name]]
    assert tl in timelines
    lo, hi = _extent(ents, tl)
    mode = MODE[name]
    if mode == "living":  # each robot's accuracy and bytes over the whole virtual time
        spans = {L.ACCURACY: (lo, hi), L.RECEIVED: (lo, hi)}
    elif mode == "dsi":  # sessions 1..n, every node adopts W at n + 1, shutdown at n + 2
        spans = {L.KT: (lo, hi), L.CONTROL: (lo, hi), L.DSI_SAMPLES: (1, hi - 2)}
        top1 = [r[tl] for p, es in ents.items() if p.startswith("/accuracy/") for r in es]
        assert max(top1) == hi - 1
    else:  # accuracy from stage 0 to the last teacher's; bytes to the shutdown
        spans = {L.ACCURACY: (lo, hi - 1), L.KT: (lo, hi), L.CONTROL: (lo, hi)}
        if mode == "sweep":
            spans[L.MACRO] = (lo, hi - 1)
    for origin, (a, b) in spans.items():
        ok, why = _covers(ents, origin, tl, a, b)
        assert ok, why


def test_the_faults_run_names_its_failed_encounters_and_robots(converted):
    tmp, _ = converted
    ents, _, _ = rows(tmp / "faults.rrd")
    ev = [(r["TextLog:level"][0], r["TextLog:text"][0]) for r in ents["/events"]]
    bad = [(lvl, t) for lvl, t in ev if lvl in ("WARN", "ERROR")]
    assert ("ERROR", "FAILED stage 2, student0 meets teacher2: no reply from teacher2/program "
                     "within 5 s (BusUnavailable)") in bad
    assert any(lvl == "ERROR" and t.startswith("FAILED stage 3, student0 meets teacher3:")
               for lvl, t in bad)
    assert any(lvl == "WARN" and t.startswith("teacher2's log ended early") for lvl, t in bad)
    # ... marked on the graph (a red ring at each robot) and on the accuracy plot
    assert {"/fleet/failed/teacher2", "/fleet/failed/teacher3"} <= set(ents)
    assert [r["stage"] for r in ents["/failures/top1"]] == [2, 3]
    ok = rows(tmp / "ccl.rrd")[0]
    assert not [r for r in ok["/events"] if r["TextLog:level"][0] in ("WARN", "ERROR")]


def test_broadcasts_are_not_robots_and_each_robot_keeps_its_colour(converted):
    tmp, _ = converted
    for name in ("dsi", "living"):
        ents, _, _ = rows(tmp / f"{name}.rrd")
        assert not [p for p in ents if p.startswith("/fleet/") and "everyone" in p], name
        labels = {lab.split("\n")[0].split(" ")[0] for r in ents["/fleet/robots"]
                  for lab in r["Points2D:labels"]}
        assert "everyone" not in labels
    ents, _, _ = rows(tmp / "dsi.rrd")
    last = ents["/fleet/robots"][-1]
    colours = dict(zip([lab.split("\n")[0] for lab in last["Points2D:labels"]],
                       last["Points2D:colors"], strict=True))
    nodes = [colours[f"dsi{k}"] for k in range(3)]
    assert len(set(nodes)) == 3  # three nodes, three hues (not three greens)


@pytest.mark.timeout(1200)
def test_each_mode_has_its_own_application_id_and_layout(rendered):
    """Recordings of different modes opened in one viewer keep their own layouts: the viewer
    keeps a blueprint per application id, and a living fleet opened while a CCL recording is
    open shows the living fleet's views, each with data."""
    from rerun.chunk import RrdReader

    tmp, empty, views = rendered
    living = {v.name for v in empty["living"]}
    assert {v.name for v in views["together"]} == living
    assert all(v.entities > 0 or v.view_class == "TextDocument" for v in views["together"])
    ids = {}
    for name in RECORDINGS:
        reader = RrdReader(str(tmp / f"{name}.rrd"))
        ids[name] = {s.application_id for s in [*reader.recordings(), *reader.blueprints()]}
    assert ids["ccl"] == ids["faults"] == {L.app_id("ccl")}
    assert len({next(iter(ids[n])) for n in ("ccl", "sweep", "dsi", "living")}) == 4


def test_a_living_fleets_encounters_have_their_own_log(converted):
    """One line per encounter, in time order, apart from the events (no flood of "in range"
    lines); those that carried nothing at DEBUG."""
    tmp, info = converted
    ents, _, _ = rows(tmp / "living.rrd")
    enc = ents["/log/encounters"]
    assert len(enc) == info["living"]["encounters"] > 0
    times = [r[L.VIRTUAL_TIME] for r in enc]
    assert times == sorted(times)
    for r in enc:
        carried = "of knowledge transfer" in r["TextLog:text"][0]
        assert r["TextLog:level"][0] == ("INFO" if carried else "DEBUG"), r
    assert not [r for r in ents["/events"] if re.search(r"in range \d|out of range",
                                                          r["TextLog:text"][0])]
