"""Render a .rrd in the real Rerun viewer, headless, and screenshot it and each of its views.

    python -m recordings.rerun_render RUN.rrd OUT.png [--views DIR] [--small WIDTH]

needs a Vulkan driver; on Debian Mesa's software one (`apt-get install mesa-vulkan-drivers`).
"""

from __future__ import annotations

import argparse
import io
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from recordings.rerun_viewer import LAVAPIPE_ICD, ViewerError, start_viewer, viewer_executable


@dataclass
class RenderedView:
    name: str
    view_class: str
    origin: str
    png: Path | None
    ink: float  # share of its screenshot's pixels that differ from its background
    entities: int  # entities with data under its origin
    reports: list[str] = field(default_factory=list)  # warnings/errors the view reported


def missing_renderer() -> str | None:
    """Why a headless render cannot run here, or None."""
    if viewer_executable() is None:
        return "no Rerun viewer executable (pip install rerun-sdk)"
    if not Path(LAVAPIPE_ICD).exists():
        return ("no Vulkan software driver (Mesa lavapipe): "
                "apt-get install mesa-vulkan-drivers")
    return None


def ink(png: bytes) -> float:
    """Share of pixels that differ from the most common colour (the panel's background)."""
    import numpy as np
    from matplotlib import image

    q = (image.imread(io.BytesIO(png), format="png")[..., :3] * 255).astype(int).reshape(-1, 3)
    colours, counts = np.unique(q, axis=0, return_counts=True)
    return float((np.abs(q - colours[counts.argmax()]).sum(1) > 30).mean())


def render(rrd: str | Path, out_png: str | Path, *, views_dir: Path | None = None,
           window_size: str = "1600x1000", settle_s: float = 3.0) -> list[RenderedView]:
    """Open `rrd` in a headless viewer, save the whole window to `out_png` and (with
    `views_dir`) each view to its own PNG; describe every view of the active blueprint."""
    return render_all([(rrd, out_png, views_dir)], window_size=window_size,
                      settle_s=settle_s)[0]


def render_all(jobs: list[tuple[str | Path, str | Path, Path | None]], *,
               window_size: str = "1600x1000", settle_s: float = 3.0,
               keep_open: frozenset[int] = frozenset()) -> list[list[RenderedView]]:
    """`render` for several recordings, one after the other in one headless viewer; each is
    closed before the next opens, except the jobs whose index is in `keep_open` (to see what
    the viewer shows of a recording opened beside another)."""
    from rerun.experimental import ViewerClient

    viewer = start_viewer(headless=True, window_size=window_size,
                          log=Path(jobs[0][1]).with_suffix(".viewer.log"))
    try:
        client = _connect(ViewerClient, viewer.url)
        out = []
        for k, (rrd, png, views_dir) in enumerate(jobs):
            out.append(_render_one(client, Path(rrd), Path(png), views_dir, settle_s))
            if k not in keep_open:
                client.close("all")
        return out
    finally:
        viewer.stop()


def _render_one(client, rrd: Path, out_png: Path, views_dir: Path | None,
                settle_s: float) -> list[RenderedView]:
    client.open(str(rrd.resolve()))
    deadline = time.monotonic() + 60
    while client.get_state().loading and time.monotonic() < deadline:
        time.sleep(0.3)
    time.sleep(settle_s)  # let the layout settle (graphs, text, fonts) before the shots
    state = client.get_state()
    client.save_screenshot(str(out_png))
    schema = client.get_recording_schema()
    paths = [str(e.entity_path) for e in schema.entities]
    views = []
    for v in state.views:
        png = _shot(client, v.view_id)
        target = None
        if views_dir is not None and png is not None:
            views_dir.mkdir(parents=True, exist_ok=True)
            target = views_dir / f"{len(views):02d}-{v.view_class}.png"
            target.write_bytes(png)
        origin = "/" + v.origin.strip("/")
        n = sum(1 for p in paths if ("/" + p.strip("/")).startswith(origin))
        views.append(RenderedView(v.name, v.view_class, v.origin, target,
                                  ink(png) if png else 0.0, n,
                                  [f"{r.severity}: {r.summary}" for r in v.reports]))
    return views


def _shot(client, view_id: str) -> bytes | None:
    """A view's screenshot; a view in a background tab is brought to the front first (a
    screenshot of a hidden view fails, and its error toast would cover the next ones)."""
    bp = client.get_blueprint()
    ref = f"view/{view_id}"
    for item in bp.blueprint.values():
        c = item.get("ContainerBlueprint", {}) if isinstance(item, dict) else {}
        tabs = c.get("contents", [])
        tabs = tabs if isinstance(tabs, list) else [tabs]
        if c.get("container_kind") == "Tabs" and ref in tabs and c.get("active_tab") != ref:
            c["active_tab"] = ref
            client.set_blueprint(bp.blueprint, store_id=bp.store_id)
            time.sleep(1.5)
    for attempt in range(3):  # a loaded machine can miss the client's deadline: try again
        try:
            return client.take_screenshot(view_id)
        except TimeoutError:
            time.sleep(2.0 * (attempt + 1))
        except ConnectionError:
            return None
    return None


def shrink(png: Path, width: int, colours: int = 256) -> None:
    """Rewrite a screenshot `width` pixels wide with a palette of `colours`: small enough to
    commit, legible still (the viewer's dark theme has few colours)."""
    from PIL import Image

    with Image.open(png) as im:
        rgb = im.convert("RGB")
    h = round(rgb.height * width / rgb.width)
    small = rgb.resize((width, h), Image.Resampling.LANCZOS)
    small.quantize(colours, method=Image.Quantize.FASTOCTREE).save(png, optimize=True)


def _connect(client_cls, url: str, wait_s: float = 30.0):
    deadline = time.monotonic() + wait_s
    while True:
        try:
            client = client_cls.connect(url)
            client.get_state()
            return client
        except Exception as e:  # noqa: BLE001 - not up yet
            if time.monotonic() > deadline:
                raise ViewerError(f"cannot reach the headless viewer at {url}: {e}") from None
            time.sleep(0.3)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m recordings.rerun_render", description=__doc__)
    p.add_argument("rrd")
    p.add_argument("png")
    p.add_argument("--views", help="folder for one screenshot per view")
    p.add_argument("--size", default="1600x1000", help="window size, e.g. 1600x1000")
    p.add_argument("--small", type=int, metavar="WIDTH",
                   help="then rewrite OUT.png WIDTH pixels wide, palette colours (for docs)")
    a = p.parse_args(argv)
    why = missing_renderer()
    if why:
        print(f"rerun_render: {why}", file=sys.stderr)
        return 2
    for v in render(a.rrd, a.png, views_dir=Path(a.views) if a.views else None,
                    window_size=a.size):
        print(f"{v.view_class:12s} {v.name!r}: {v.entities} entities, ink {v.ink:.3f}"
              f"{' ' + '; '.join(v.reports) if v.reports else ''}")
    if a.small:
        shrink(Path(a.png), a.small)
    print(f"wrote {a.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
