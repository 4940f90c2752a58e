"""`fleet up --rerun` / `--rerun-save FILE`: open the live view, or say in one line why not."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from recordings.rerun_view import FleetView

HINT = "use --rerun-save FILE to write the view to a file instead"


def open_view(run_id: str, mode: str, file: Path | None,
              warn: Callable[[str], None], *, dsi: bool = False) -> FleetView | None:
    """A soft live view (its failures never fail the run), or None after one warning line."""
    try:
        from recordings.rerun_view import FleetView
        from recordings.rerun_viewer import ViewerError, start_viewer
    except ImportError as e:
        warn(f"warning: no Rerun view ({e}); pip install -e '.[rerun]'")
        return None
    try:
        if mode == "save":
            return FleetView(run_id, save=file, soft=True, warn=warn, dsi=dsi)
        viewer = start_viewer(headless=False)
        return FleetView(run_id, url=viewer.url, soft=True, warn=warn, dsi=dsi)
    except ViewerError as e:
        warn(f"warning: {e}; the run goes on without a live view ({HINT})")
    except Exception as e:  # noqa: BLE001 - a view must never stop the run
        warn(f"warning: the Rerun view could not start ({type(e).__name__}: {e}); {HINT}")
    return None
