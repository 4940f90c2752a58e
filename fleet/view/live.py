"""`fleet up --rerun` / `--rerun-save FILE`: open the live view, or say in one line why not."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from recordings.rerun_view import FleetView

HINT = "use --rerun-save FILE to write the view to a file instead"


def open_view(run_id: str, mode: str, file: Path | None,
              warn: Callable[[str], None], *, dsi: bool = False,
              run_mode: str | None = None) -> FleetView | None:
    """A soft live view (its failures never fail the run), or None after one warning line.
    `run_mode` (ccl, sweep, dsi, living) picks its application id and layout; without it,
    DSI if `dsi`, else CCL until the plan says otherwise (a living fleet's plan does)."""
    try:
        from recordings.rerun_view import FleetView
        from recordings.rerun_viewer import ViewerError, start_viewer
    except ImportError as e:
        warn(f"warning: no Rerun view ({e}); pip install -e '.[rerun]'")
        return None
    try:
        kind = run_mode or ("dsi" if dsi else "ccl")
        if mode == "save":
            return FleetView(run_id, mode=kind, save=file, soft=True, warn=warn)
        viewer = start_viewer(headless=False)
        return FleetView(run_id, mode=kind, url=viewer.url, soft=True, warn=warn)
    except ViewerError as e:
        warn(f"warning: {e}; the run goes on without a live view ({HINT})")
    except Exception as e:  # noqa: BLE001 - a view must never stop the run
        warn(f"warning: the Rerun view could not start ({type(e).__name__}: {e}); {HINT}")
    return None
