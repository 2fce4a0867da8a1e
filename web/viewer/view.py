"""The part every view shares: a GUI folder and a scene root of its own in one tab."""

from __future__ import annotations

from typing import Any

import numpy as np
from lidarbench.web.viewer.context import ViewContext
from lidarbench.web.viewer.host import ViewHost


class View:
    """Subclasses fill `reset`, `build_gui`, `build_scene`, `update`; nodes live under /<root>/ and
    are kept in `self.nodes` by name (tests read them). A view reaches its tab only through
    `self.host` (host.ViewHost)."""

    title = "view"
    root_name = "/view"

    def __init__(self, host: ViewHost) -> None:
        self.host = host
        self.client = host.client
        self.ctx: ViewContext | None = None
        self.folder: Any = None
        self.root: Any = None
        self.nodes: dict[str, Any] = {}
        self.active = False

    def load(self, ctx: ViewContext) -> None:
        """Show a (new) sequence: everything of the previous one is dropped first."""
        self.close()
        self.reset()
        self.ctx = ctx
        order = {"Browse": 10, "Calibration": 11, "Map": 12, "Compare": 13}.get(self.title, 20)
        self.folder = self.client.gui.add_folder(self.title, order=order, visible=False)
        self.root = self.client.scene.add_frame(self.root_name, show_axes=False, visible=False)
        with self.folder:
            self.build_gui()
        self.build_scene()

    def reset(self) -> None:
        """Forget every per-sequence state (caches, loaded series, what was drawn)."""
        return None

    def mark(self) -> None:
        """A control of this view changed: ask the host for a render."""
        self.host.request_render()

    def build_gui(self) -> None:
        return None

    def build_scene(self) -> None:
        return None

    def scene_path(self, name: str) -> str:
        """The scene-tree path of a node: one level under the view's root, whatever the name holds
        (a topic's slashes would make empty levels and implicit parent frames)."""
        return f"{self.root_name}/" + name.strip("/").replace("//", "/").replace("/", "__")

    def node(self, name: str, handle: Any) -> Any:
        self.nodes[name] = handle
        return handle

    def set_active(self, active: bool) -> None:
        self.active = active
        if self.folder is not None:
            self.folder.visible = active
        if self.root is not None:
            self.root.visible = active

    def update(self, t: float) -> bool:
        return False

    def frame_camera(self) -> None:
        return None

    def look(self, target: np.ndarray, distance: float) -> None:
        """Put this tab's camera at `distance` from target, looking down at 35 degrees."""
        target = np.asarray(target, dtype=float)
        offset = np.array([-0.8, -0.8, 1.0])
        offset = offset / np.linalg.norm(offset) * max(distance, 1.0)
        cam = self.client.camera
        cam.up_direction = (0.0, 0.0, 1.0)
        cam.position = tuple(target + offset)
        cam.look_at = tuple(target)

    def scene_mesh(self) -> Any:
        """The digital twin's scene mesh of this sequence (pipeline.sequence's TwinRun), or None."""
        twin = self.ctx.files.twin if self.ctx is not None else None
        return twin.mesh if twin is not None and twin.mesh.is_file() else None

    def add_scene_mesh(self, name: str, path: Any, origin: np.ndarray) -> Any:
        """The digital twin's scene mesh (.scene.ply, world frame) drawn in this view's scene frame
        (world minus `origin`), translucent so clouds and paths inside it stay visible."""
        import open3d as o3d

        mesh = o3d.io.read_triangle_mesh(str(path))
        vertices = (np.asarray(mesh.vertices, dtype=np.float64) - origin).astype(np.float32)
        return self.node(name, self.client.scene.add_mesh_simple(
            f"{self.root_name}/{name}", vertices, np.asarray(mesh.triangles, np.uint32), color=(150, 160, 175),
            opacity=0.35, flat_shading=True, side="double", cast_shadow=False, receive_shadow=False))

    def shutdown(self) -> None:
        """The tab is gone: stop background work (after close())."""
        return None

    def close(self) -> None:
        # Children were added after their parents: remove them first so no removal cascades twice.
        for handle in reversed(list(self.nodes.values())):
            try:
                handle.remove()
            except Exception:  # already removed with its parent
                pass
        self.nodes.clear()
        for h in (self.root, self.folder):
            if h is not None:
                try:
                    h.remove()
                except Exception:
                    pass
        self.root = self.folder = None
