"""A browser's own arrangement of the viewer (view, side-panel placement and size, Browse/Map/timeline
settings), kept in that browser's localStorage through viser's public `client.local_storage` API.

viser 1.1 keeps panel placement on the client and never reports a user's drag back to the server
(PanelHandle: "placement ... is never read back from clients"), so what can be remembered is what
the server sets: the Layout folder's placement controls and every bound control. Each browser
profile has its own localStorage, so two browsers keep two arrangements and a new one starts from
the defaults; nothing is stored on the server."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

STORAGE_KEY = "lidarbench-layout-v1"
PLACEMENTS = ("docked right", "docked left", "floating", "minimised")
CONTROL_PLACEMENTS = ("floating", "docked left", "docked right")  # viser's control panel floats by default
DEFAULT_PANEL_WIDTH = 480.0
DEFAULT_PANEL_HEIGHT = 520.0
MAX_BYTES = 16_000  # a stored layout is a few hundred bytes; anything far larger is not ours


def _coerce(value: Any, handle: Any) -> Any:
    """`value` as the handle's type when it is a value the handle accepts, else None."""
    current = handle.value
    options = getattr(handle, "options", None)
    if isinstance(current, bool):
        return value if isinstance(value, bool) else None
    if options is not None:
        return value if isinstance(value, str) and value in options else None
    if isinstance(current, int | float) and isinstance(value, int | float) and not isinstance(value, bool):
        lo, hi = getattr(handle, "min", None), getattr(handle, "max", None)
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            return None
        return type(current)(value)
    return None


@dataclass
class Layout:
    """One tab's remembered settings (plain values by name) and where they go: `save` writes them to
    the tab's browser. Names are "<area>.<control>", e.g. "browse.colour_by"."""

    values: dict[str, Any] = field(default_factory=dict)
    client: Any = None  # viser.ClientHandle; None: nothing is written (tests of the rules)

    @classmethod
    def parse(cls, text: str | None, client: Any = None) -> Layout:
        """A stored layout; anything unreadable is the defaults (a browser's storage is user input)."""
        values: dict[str, Any] = {}
        if text and len(text) <= MAX_BYTES:
            try:
                loaded = json.loads(text)
            except ValueError:
                loaded = None
            if isinstance(loaded, dict):
                values = {str(k): v for k, v in loaded.items() if isinstance(v, str | int | float | bool)}
        return cls(values, client)

    @classmethod
    def read(cls, client: Any, timeout: float = 10.0) -> Layout:
        """The layout the client's browser keeps (the defaults when it keeps none or does not answer)."""
        try:
            text = client.local_storage.get_item(STORAGE_KEY, timeout=timeout)
        except (RuntimeError, TimeoutError):
            text = None
        return cls.parse(text, client)

    def get(self, name: str, default: Any) -> Any:
        value = self.values.get(name, default)
        return value if type(value) is type(default) or (isinstance(default, float) and isinstance(value, int)) \
            else default

    def set(self, name: str, value: Any) -> None:
        if self.values.get(name) == value:
            return
        self.values[name] = value
        self.save()

    def save(self) -> None:
        if self.client is None:
            return
        try:
            self.client.local_storage.set_item(STORAGE_KEY, json.dumps(self.values, sort_keys=True))
        except Exception:  # the tab went away: nothing to keep it for
            pass

    def clear(self) -> None:
        self.values.clear()
        if self.client is not None:
            try:
                self.client.local_storage.remove_item(STORAGE_KEY)
            except Exception:
                pass

    def bind(self, handle: Any, name: str) -> Any:
        """Give a GUI control its remembered value (when the control accepts it) and remember every
        later change. Call before the view adds its own on_update (no render for the restore)."""
        stored = _coerce(self.values[name], handle) if name in self.values else None
        if stored is not None and stored != handle.value:
            handle.value = stored
        handle.on_update(lambda _: self.set(name, handle.value))
        return handle


def place_controls(main_panel: Any, placement: str) -> None:
    """Put viser's control panel (gui.main_panel) where the layout says."""
    if placement == "docked left":
        main_panel.dock_left()
    elif placement == "docked right":
        main_panel.dock_right()
    else:
        main_panel.float(x=-15, y=15)


def place_panel(panel: Any, placement: str, width: float, height: float) -> None:
    """Put a viser panel where the layout says (PanelHandle's imperative placement commands)."""
    if placement == "docked left":
        panel.dock_left()
    elif placement == "floating":
        panel.float(x=-15, y=15, width=width, height=height)
    else:
        panel.dock_right()
    if placement != "floating":
        panel.set_width(width)
    if placement == "minimised":
        panel.minimize()
    else:
        panel.expand()
