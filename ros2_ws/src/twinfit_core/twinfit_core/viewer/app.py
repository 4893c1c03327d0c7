"""The viser layer of ``twinfit view``: scene nodes, timeline controls and the clearance plot.

Everything posed comes from :class:`~twinfit_core.viewer.model.ViewerModel`; this module only
turns it into viser scene nodes (one mesh per body: capsules as trimesh capsules, the table as a
box, the parts as their meshes, B2's relative path as a line fixed to B1) and moves them when the
time slider changes. viser serves its own web client (three.js, from the wheel) over one local
HTTP/websocket port, so nothing is built or downloaded.

Controls: the time slider, play/pause, the playback speed, the planned phase, the clearance and
closest pair at the slider's time (the pair is drawn red in the scene), the clearance plot with
the current time marked, and with a bag the executed arms (translucent, orange) beside the planned
ones with their largest joint deviation.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np

from twinfit_core import se3
from twinfit_core.viewer.model import Body, SceneState, ViewerModel

COLORS = {"link": (170, 178, 190), "gripper": (70, 74, 82), "finger": (40, 42, 48), "box": (196, 170, 130),
          "B1": (60, 130, 220), "B2": (80, 190, 110)}
EXECUTED_COLOR = (255, 150, 40)
EXECUTED_OPACITY = 0.35
HIGHLIGHT = (230, 30, 30)
PATH_COLOR = (200, 40, 160)
WAITING_OPACITY = 0.45  # parts before the grippers close on them
FRAME_RATE_HZ = 30.0


def wxyz(T: np.ndarray) -> np.ndarray:
    """viser's (w, x, y, z) quaternion of a pose's rotation."""
    x, y, z, w = se3.matrix_to_quat(np.asarray(T)[:3, :3])
    return np.array([w, x, y, z])


def body_mesh(body: Body, model: ViewerModel) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (in the body's own frame) and faces of a body."""
    import trimesh

    if body.kind == "part":
        V, F = model.parts[body.name]
        return np.asarray(V, dtype=np.float32), np.asarray(F, dtype=np.int32)
    if body.kind == "box":
        mesh = trimesh.creation.box(extents=body.size)
    elif body.length > 1e-9:
        mesh = trimesh.creation.capsule(height=body.length, radius=body.radius, count=[20, 20])
    else:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=body.radius)
    return np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces, dtype=np.int32)


class ViewerApp:
    """A viser server showing ``model``; :attr:`time` is the shown time, :meth:`show` moves the scene."""

    def __init__(self, model: ViewerModel, host: str = "127.0.0.1", port: int = 8080) -> None:
        import viser

        self.model = model
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.bodies = model.bodies()
        self.planned: dict[str, Any] = {}
        self.executed: dict[str, Any] = {}
        self.highlighted: list[str] = []
        self.time = 0.0
        self.playing = False
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._build_scene()
        self._build_gui()
        self.show(0.0)
        self._player = threading.Thread(target=self._play_loop, name="twinfit-view-player", daemon=True)
        self._player.start()

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.port}"

    # ------------------------------------------------------------------ scene
    def _build_scene(self) -> None:
        scene = self.server.scene
        scene.set_up_direction("+z")
        # in front of the table, above it: both arms and the parts between them in the upper part of
        # the view, clear of the clearance plot's window at the bottom
        self.server.initial_camera.position = (0.3, -1.45, 0.85)
        self.server.initial_camera.look_at = (0.0, 0.0, -0.05)
        table = self.model.cell.table
        scene.add_grid("/floor", width=4.0, height=4.0, cell_size=0.25, position=(0.0, 0.0, -table.height))
        for body in self.bodies:
            V, F = body_mesh(body, self.model)
            color = COLORS.get(body.name, COLORS.get(body.kind, (150, 150, 150)))
            if body.arm is None and body.kind != "part":
                root = "/cell"
            elif body.kind == "part":
                root = "/planned/parts"
            else:
                root = f"/planned/{body.arm}"
            self.planned[body.key] = scene.add_mesh_simple(f"{root}/{_node(body.key)}", V, F, color=color)
            if self.model.executed is not None and body.arm is not None:
                self.executed[body.key] = scene.add_mesh_simple(
                    f"/executed/{body.arm}/{_node(body.key)}", V, F, color=EXECUTED_COLOR, opacity=EXECUTED_OPACITY)
        rel = self.model.plan.relative_path[:, :3, 3]
        self.path = scene.add_spline_catmull_rom("/planned/relative_path", rel, thickness=0.002, color=PATH_COLOR)

    # ------------------------------------------------------------------ controls
    def _build_gui(self) -> None:
        import viser.uplot as uplot

        gui = self.server.gui
        m = self.model
        p = m.plan
        gui.configure_theme(control_width="large", show_logo=False, show_share_button=False)
        gui.set_panel_label("twinfit view")
        gui.add_markdown(f"**plan {p.plan_id}**: `{p.assembly}`, {p.algorithm} ({p.objective})  \n{m.label}")
        if m.notes:
            gui.add_markdown("\n".join(f"- {n}" for n in m.notes))
        self.slider = gui.add_slider("time (s)", 0.0, max(math.ceil(m.duration * 100.0) / 100.0, 0.01), 0.01, 0.0)
        self.play_button = gui.add_button("Play", icon=None)
        self.speed = gui.add_slider("speed", 0.1, 4.0, 0.1, 1.0)
        self.phase_text = gui.add_text("phase", "", disabled=True)
        self.clearance_text = gui.add_text("clearance", "", disabled=True)
        self.show_executed = None
        self.deviation_text = None
        if m.executed is not None:
            self.show_executed = gui.add_checkbox("executed arms (bag)", True)
            self.deviation_text = gui.add_text("deviation", "", disabled=True)
            self.show_executed.on_update(lambda _e: self.show(self.time))
        self.plot = None
        if m.clearance is not None:
            c = m.clearance
            self._plot_x = c.times
            self._plot_y = np.minimum(c.distance, c.horizon) * 1e3
            self._plot_margin = np.full(len(c.times), m.worlds["open"].margin * 1e3)
            top = float(max(np.nanmax(self._plot_y), self._plot_margin[0]) * 1.15)
            # a window over the lower left of the scene, so the plot reads under the motion it belongs to
            self.plot_panel = gui.add_panel()
            with self.plot_panel.add_tab("clearance"):
                self.plot = gui.add_uplot(
                    data=self._plot_data(0.0),
                    series=(uplot.Series(label="t (s)"),
                            uplot.Series(label="clearance (mm)", stroke="#1f6fd1", width=2),
                            uplot.Series(label="margin (mm)", stroke="#d13030", dash=[4, 4], width=1),
                            uplot.Series(label="now", stroke="#e0a000", width=0,
                                         points={"show": True, "size": 10, "fill": "#e0a000"})),
                    scales={"x": {"time": False, "range": (0.0, float(m.duration))}, "y": {"range": (0.0, top)}},
                    title="clearance along the operation", height=200, aspect=3.0)
            self.plot_panel.float(x=12, y=-12, width=620, height=270)
        self.slider.on_update(lambda _e: self.show(float(self.slider.value)))
        self.play_button.on_click(lambda _e: self.toggle_play())

    def _plot_data(self, t: float) -> tuple[np.ndarray, ...]:
        marker = np.full(len(self._plot_x), np.nan)
        k = int(np.argmin(np.abs(self._plot_x - t)))
        marker[k] = self._plot_y[k]
        return (self._plot_x, self._plot_y, self._plot_margin, marker)

    def toggle_play(self) -> None:
        with self._lock:
            if not self.playing and self.time >= self.model.duration - 1e-6:
                self.time = 0.0
            self.playing = not self.playing
            self.play_button.label = "Pause" if self.playing else "Play"

    def _play_loop(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(1.0 / FRAME_RATE_HZ):
            now = time.monotonic()
            dt, last = now - last, now
            if not self.playing:
                continue
            t = self.time + dt * float(self.speed.value)
            if t >= self.model.duration:
                t = self.model.duration
                self.toggle_play()
            self.slider.value = round(t, 2)  # its on_update callback shows it

    # ------------------------------------------------------------------ moving the scene
    def show(self, t: float) -> SceneState:
        """Pose every node at time ``t``; returns the planned state shown."""
        with self._lock, self.server.atomic():
            self.time = float(t)
            state = self.model.state(t)
            self._pose(self.planned, state, waiting=not state.parts_held)
            B1 = state.parts["B1"]
            self.path.position, self.path.wxyz = B1[:3, 3], wxyz(B1)
            for key in self.highlighted:
                body = self._body(key)
                self.planned[key].color = COLORS.get(body.name, COLORS.get(body.kind, (150, 150, 150)))
            self.highlighted = [k for k in self.model.pair_keys(state.pair, state) if k in self.planned]
            for key in self.highlighted:
                self.planned[key].color = HIGHLIGHT
            self.phase_text.value = state.phase
            if state.clearance is not None:
                c = self.model.clearance
                value = f">= {c.horizon * 1e3:.0f} mm" if c is not None and state.clearance >= c.horizon \
                    else f"{state.clearance * 1e3:.1f} mm"
                pair = " - ".join(state.pair) if state.pair else ""
                self.clearance_text.value = f"{value}  {pair}".strip()
            if self.plot is not None:
                self.plot.data = self._plot_data(t)
            if self.executed:
                shown = self.show_executed is None or bool(self.show_executed.value)
                ex = self.model.executed_state(t)
                if ex is not None and shown:
                    self._pose(self.executed, ex)
                    if self.deviation_text is not None:
                        dev = float(np.max(np.abs(ex.q - state.q)))
                        self.deviation_text.value = f"{np.degrees(dev):.2f} deg (largest joint)"
                else:
                    for h in self.executed.values():
                        h.visible = False
            return state

    def _body(self, key: str) -> Body:
        return next(b for b in self.bodies if b.key == key)

    def _pose(self, handles: dict[str, Any], state: SceneState, waiting: bool = False) -> None:
        for key, (T, visible) in self.model.poses(state, self.bodies).items():
            h = handles.get(key)
            if h is None:
                continue
            h.position = T[:3, 3]
            h.wxyz = wxyz(T)
            h.visible = visible
            if key in ("B1", "B2") and handles is self.planned:
                h.opacity = WAITING_OPACITY if waiting else None

    def wait(self, timeout: float | None = None) -> bool:
        """Block until :meth:`close` (or ``timeout`` s); True once closed."""
        return self._stop.wait(timeout)

    def close(self) -> None:
        self._stop.set()
        self._player.join(timeout=2.0)
        self.server.stop()


def _node(key: str) -> str:
    """A scene-node name of a body key (one path component)."""
    return key.replace("/", "_").replace("@", "_").replace("+", "_")
