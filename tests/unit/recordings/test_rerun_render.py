"""The default view as a person sees it: a converted recording rendered in the real viewer."""

from __future__ import annotations

import pytest

pytest.importorskip("rerun")
from matplotlib import image  # noqa: E402

from recordings.rerun_convert import mcap_to_rrd  # noqa: E402
from recordings.rerun_render import missing_renderer, render_all  # noqa: E402
from recordings.rerun_view import FleetView  # noqa: E402
from tests.helpers.view import with_records  # noqa: E402

VIEWS = {  # the default blueprint's views (recordings/rerun_layout.py)
    "who talks to whom (bytes on each arrow)", "campus: classes and sessions (north up)",
    "knowledge-transfer bytes, cumulative (robot -> robot)",
    "control bytes, cumulative (supervisor <-> robot)", "student accuracy after each stage",
    "totals per stage, kind and link", "events", "messages", "message sizes (bytes)",
    "bytes per stage"}


@pytest.mark.timeout(240)
def test_converted_recording_renders_every_view_with_data(tmp_path):
    why = missing_renderer()
    if why:
        pytest.skip(f"cannot render headless here: {why}")
    rrd = tmp_path / "view.rrd"
    mcap_to_rrd(with_records("ccl_small", tmp_path / "fleet.mcap"), rrd)
    empty = FleetView("empty", save=tmp_path / "empty.rrd")  # the same views, no data
    empty.rec.log("baseline", empty.rr.TextDocument("nothing in any view"), static=True)
    empty.close()
    empty_views, views = render_all([(tmp_path / "empty.rrd", tmp_path / "empty.png", None),
                                     (rrd, tmp_path / "view.png", tmp_path / "views")])
    baseline = {v.name: v.ink for v in empty_views}
    assert image.imread(tmp_path / "view.png").shape[:2] == (1000, 1600)
    assert {v.name for v in views} == VIEWS == set(baseline)
    for v in views:
        assert v.png is not None, f"{v.name}: no screenshot"
        assert not [r for r in v.reports if r.lower().startswith("error")], v.reports
        assert v.entities > 0, f"{v.name}: no data under {v.origin}"
        # drawn, not an empty panel: clearly more ink than the same view without data
        assert v.ink > 1.3 * baseline[v.name] + 0.005, (v.name, v.ink, baseline[v.name])
