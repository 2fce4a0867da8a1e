"""What a view may ask of the tab that hosts it (the session): the views see this interface, not
the session's internals, so app.py imports the views and no view imports app.py."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

from lidarbench.web.viewer.layout import Layout
from lidarbench.web.viewer.playback import Clock


class ViewHost(Protocol):
    """One browser tab as its views see it."""

    client: Any  # viser.ClientHandle of the tab
    layout: Layout  # this browser's remembered settings: views bind their controls to it

    def place_side_panel(self, panel: Any) -> None:
        """Put a view's viser panel where this browser's layout says."""
        ...

    @property
    def clock(self) -> Clock:
        """The tab's sequence time (read it; the host moves it)."""
        ...

    def request_render(self) -> None:
        """Render the active view again at the current time (a control changed)."""
        ...

    def recheck_hidden(self) -> bool:
        """Read the server's hidden-ground-truth setting again; True when it changed (the host then
        reloads the sequence, so the caller must not compute anything from the ground truth)."""
        ...

    def fit_time_range(self, start: float, end: float) -> None:
        """Make the timeline [start, end] (a sequence with neither bag nor ground truth)."""
        ...

    def map_levels(self, path: Path) -> Any:
        """The levels of detail of a built map (map_view.MapLevels), shared by the tabs."""
        ...
