"""The viser views over a `FlightData`: 3-D scene, uPlot plots, transport bar and panels.

One `Dashboard` per server. Every view update goes through one render thread that coalesces
playhead requests (scrub events, the play clock, live data) so a burst of slider events never
queues work: the newest time wins. The play clock is that same thread (viser 1.1 has no
timeline widget, FACTS.md). Setting ``slider.value`` from the server fires ``on_update`` with
``event.client is None``; those echoes are ignored.

Plots: each chart holds the whole flight, decimated once per flight to `data.PLOT_POINTS` and
sent once (again only when live data grows). The playhead is the grid line of a third, label-less
axis on the x scale whose only split is the playhead time, so moving it sends a few hundred
bytes per chart instead of the data. Every array sent is finite — a NaN blanks a uPlot
(FACTS.md) — and `plot_arrays` asserts it.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import viser
from geol1.tools.dashboard.data import SEVERITY, FlightData, PlotSpec, ViewerTrack

from geol1.vehicle import Vehicle

TRAIL_POINTS = 600  # polyline points per trail (a software renderer pays per segment)
SPEEDS = ("0.1×", "0.25×", "0.5×", "1×", "2×", "5×", "10×")
RENDER_HZ = 30.0
PLOT_PERIOD_PLAYING = 0.25  # s between plot refreshes while playing or live (scrubs: immediate)
# Shadow maps cost a software WebGL renderer (headless Chromium) far more than they show here.
NO_SHADOW = {"cast_shadow": False, "receive_shadow": False}


def speed_of(label: str) -> float:
    return float(label.rstrip("×"))


@dataclass
class PlotView:
    spec: PlotSpec
    handle: viser.GuiUplotHandle
    grid: np.ndarray  # s from flight start, uniform
    ys: tuple[np.ndarray, ...]


def plot_arrays(grid: np.ndarray, ys: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    """uPlot data (x, y1..yk): float64, equal lengths, sorted x, all finite (else it raises)."""
    out = (np.asarray(grid, dtype=np.float64), *(np.asarray(y, dtype=np.float64) for y in ys))
    for a in out:
        if a.shape != out[0].shape or not np.all(np.isfinite(a)):
            raise AssertionError("non-finite or ragged uPlot data")  # would blank the chart
    if np.any(np.diff(out[0]) < 0):
        raise AssertionError("uPlot x data must be sorted")
    return out


def fig(v: float) -> str:
    """A summary figure to 3 significant digits, as `geol1 sil`'s table (QA: Ψ of an L1 hover,
    ~4e-5, printed as 0.0000 in a fixed .4f)."""
    return f"{v:.3g}"


def set_slider_marks(slider: object, marks: tuple[tuple[float, str], ...]) -> None:
    """Set an existing viser slider's marks (value, label); () clears them.

    viser 1.1 takes ``marks=`` only in ``add_slider``; after creation they are the handle's
    ``_marks`` prop (tuple of ``GuiSliderMark``), which, assigned, is sent to the browser like
    any prop (QA: ``slider.marks = ...`` only set a plain attribute: no mark ever showed)."""
    from viser._gui_api import _build_slider_marks

    slider._marks = _build_slider_marks(tuple(marks)) if marks else None  # type: ignore[attr-defined]


def playhead_axes(t_rel: float) -> tuple[dict, ...]:
    """uPlot axes: x, y, and the playhead — an x-scale axis whose single split at ``t_rel`` (s)
    draws one vertical grid line across the chart."""
    return (
        {},
        {"size": 52},
        {
            "scale": "x",
            "side": 0,
            "splits": (float(t_rel),),
            "values": ("",),
            "size": 2,
            "gap": 0,
            "grid": {"show": True, "stroke": "#d62728", "width": 2},
            "ticks": {"show": False},
        },
    )


class Dashboard:
    """Views of one flight (replay) or of a growing one (live, `set_flight` called repeatedly)."""

    def __init__(
        self,
        server: viser.ViserServer,
        fd: FlightData,
        *,
        live: bool = False,
        vehicle: Vehicle | None = None,
        commands: CommandPanel | None = None,
        recover: Callable[[], str] | None = None,
    ) -> None:
        self.server = server
        self.live = live
        self.vehicle = vehicle or Vehicle()
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.fd = fd
        self.track = ViewerTrack.of(fd)
        self._t = fd.t_start if not live else fd.t_end
        self._playing = False
        self._flight_version = 0
        self._shown = (None, -1)  # (t, version) last drawn in the scene
        self._plotted = (None, -1)
        self._last_plot_wall = 0.0
        self._last_trail_wall = 0.0
        self._last_text_wall = 0.0
        self._status_count = -1
        self.render_count = 0  # scene updates done (tests and benchmarks read these)
        self.plot_count = 0
        self._scrubbed = True
        self._flight_dirty = False
        self._last_tick = time.monotonic()

        server.gui.configure_theme(
            control_width="medium", brand_color=(30, 110, 200), show_share_button=False
        )
        server.scene.set_up_direction("+z")
        lo, hi = self.track.p.min(axis=0), self.track.p.max(axis=0)
        centre = 0.5 * (lo + hi)
        r = max(float(np.max(hi - lo)), 1.0)
        server.initial_camera.look_at = tuple(centre)
        server.initial_camera.position = tuple(centre + np.array([-1.1 * r, -1.3 * r, 0.9 * r]))
        self._build_scene()
        self._build_gui(commands, recover)
        self._apply_flight()
        self._thread = threading.Thread(
            target=self._render_loop, name="dashboard-render", daemon=True
        )
        self._thread.start()

    # ------------------------------------------------------------------ public
    @property
    def t(self) -> float:
        return self._t

    @property
    def playing(self) -> bool:
        return self._playing

    def seek(self, t: float) -> None:
        """Move the playhead (s, absolute time like the signals)."""
        with self._lock:
            self._t = min(max(float(t), self.fd.t_start), self.fd.t_end)
            self._scrubbed = True
        self._wake.set()

    def play(self, on: bool = True) -> None:
        with self._lock:
            if on and not self.live and self._t >= self.fd.t_end:
                self._t = self.fd.t_start
            self._playing = on
            self._last_tick = time.monotonic()
        self._play_label(on)
        self._wake.set()

    def set_flight(self, fd: FlightData) -> None:
        """Swap in newer data (live mode); the playhead follows the newest sample if following.

        Cheap: the scene uses the new poses on the next render tick; plots and panels are
        rebuilt by the render thread at most every `PLOT_PERIOD_PLAYING`.
        """
        track = ViewerTrack.of(fd)
        with self._lock:
            self.fd = fd
            self.track = track
            self._flight_version += 1
            self._flight_dirty = True
            if self.live and self.follow_live.value:
                self._t = fd.t_end
            self._t = min(max(self._t, fd.t_start), fd.t_end)
        self._wake.set()

    def _play_label(self, playing: bool) -> None:
        self.play_button.label = "Pause" if playing else "Play"
        self.play_button.icon = viser.Icon.PLAYER_PAUSE if playing else viser.Icon.PLAYER_PLAY

    def set_status(self, text: str) -> None:
        """One line under the title (e.g. decoding progress); empty hides it."""
        self.status_line.content = text
        self.status_line.visible = bool(text)

    def offer_recovery(self, recover: Callable[[], str]) -> None:
        """Show the “Recover log” button (a truncated log); ``recover()`` returns a result line."""
        self._recover = recover
        self.recover_button.visible = True

    def wait_drawn(self, timeout: float = 5.0) -> bool:
        """Block until the scene and plots show the current playhead (tests, benchmarks)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                want = (self._t, self._flight_version)
                if self._shown == want and self._plotted == want:
                    return True
            self._wake.set()
            time.sleep(0.005)
        return False

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)

    # ------------------------------------------------------------------ scene
    def _build_scene(self) -> None:
        sc = self.server.scene
        sc.configure_default_lights(cast_shadow=False)
        if os.environ.get("GEOL1_DASHBOARD_ENV_MAP", "0") != "1":
            # the HDRI environment costs a software renderer (headless Chromium) ~15 s of
            # shader and PMREM work before the page answers input; the default lights suffice
            sc.configure_environment_map(None)
        sc.add_grid(
            "/ground",
            width=12.0,
            height=12.0,
            plane="xy",
            cell_size=0.5,
            section_size=1.0,
            cell_color=(200, 205, 215),
            section_color=(120, 130, 150),
            shadow_opacity=0.0,
        )
        sc.add_frame("/world_axes", axes_length=0.3, axes_radius=0.008)
        arm = self.vehicle.arm_length
        flu = self.vehicle.rotor_positions * np.array([1.0, -1.0, -1.0])  # body FRD -> FLU
        self.quad = sc.add_frame("/quad", show_axes=False)
        self.ghost = sc.add_frame("/ghost", show_axes=False)
        for root, opacity, col in (
            (self.quad, None, (40, 40, 48)),
            (self.ghost, 0.35, (90, 160, 255)),
        ):
            n = root.name
            for k, p in enumerate(flu[:2]):  # one arm through rotors 1-2, one through 3-4
                yaw = math.atan2(p[1], p[0])
                sc.add_box(
                    f"{n}/arm{k}",
                    color=col,
                    dimensions=(2 * arm, 0.018, 0.012),
                    opacity=opacity,
                    **NO_SHADOW,
                    wxyz=(math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)),
                )
            sc.add_box(
                f"{n}/body", color=col, dimensions=(0.09, 0.06, 0.035), opacity=opacity, **NO_SHADOW
            )
            for i, p in enumerate(flu):
                front = p[0] > 0
                rc = (230, 80, 60) if front else (70, 80, 95)
                if opacity is not None:
                    rc = (120, 180, 255)
                sc.add_cylinder(
                    f"{n}/rotor{i + 1}",
                    radius=0.065,
                    height=0.008,
                    color=rc,
                    opacity=opacity or 0.9,
                    **NO_SHADOW,
                    position=(p[0], p[1], 0.012),
                    radial_segments=24,
                )
        sc.add_frame("/quad/axes", axes_length=0.12, axes_radius=0.005)
        self.thrust = sc.add_arrows(
            "/quad/thrust",
            points=np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, 0.3]]]),
            colors=(250, 170, 0),
            shaft_radius=0.008,
            head_radius=0.02,
            head_length=0.04,
        )
        self.desired = sc.add_icosphere(
            "/desired", radius=0.035, color=(40, 190, 90), opacity=0.9, **NO_SHADOW
        )
        self.desired_axes = sc.add_frame("/desired/axes", axes_length=0.1, axes_radius=0.004)
        self.trail = None
        self.trail_d = None

    def _set_trails(self, t_hi: float) -> None:
        sc = self.server.scene
        p = self.track.path("p", t_hi, n=TRAIL_POINTS)
        if len(p) >= 2:
            seg = np.stack([p[:-1], p[1:]], axis=1).astype(np.float32)
            if self.trail is None:
                self.trail = sc.add_line_segments(
                    "/trail/actual",
                    seg,
                    colors=(220, 60, 60),
                    thickness=2.0,
                    thickness_units="screen",
                )
            else:
                self.trail.points = seg

    def _set_desired_path(self) -> None:
        p = self.track.path("p_d", n=TRAIL_POINTS)
        if len(p) >= 2:
            seg = np.stack([p[:-1], p[1:]], axis=1).astype(np.float32)
            if self.trail_d is None:
                self.trail_d = self.server.scene.add_line_segments(
                    "/trail/desired",
                    seg,
                    colors=(40, 170, 80),
                    thickness=1.5,
                    thickness_units="screen",
                )
            else:
                self.trail_d.points = seg

    def _draw_scene(self, t: float) -> None:
        s = self.track.at(t)
        fd = self.fd
        f = fd.f.at(t) if fd.f is not None else fd.m_g
        L = 0.3 * float(f) / fd.m_g if math.isfinite(float(f)) else 0.0  # 0.3 m at hover thrust
        with self.server.atomic():
            self.quad.position = s["p"]
            self.quad.wxyz = s["q"]
            self.ghost.position = s["p"]
            self.ghost.wxyz = s["q_hat"]
            self.ghost.visible = fd.R_hat is not None and self.show_ghost.value
            self.desired.position = s["p_d"]
            self.desired_axes.wxyz = s["q_d"]
            self.thrust.points = np.array(
                [[[0.0, 0.0, 0.0], [0.0, 0.0, max(L, 1e-3)]]], dtype=np.float32
            )
        if self.follow_cam.value:
            for client in self.server.get_clients().values():
                cam = client.camera
                off = np.asarray(cam.position) - np.asarray(cam.look_at)
                with client.atomic():
                    cam.look_at = s["p"]
                    cam.position = s["p"] + off

    # ------------------------------------------------------------------ gui
    def _build_gui(self, commands: CommandPanel | None, recover: Callable[[], str] | None) -> None:
        gui = self.server.gui
        fd = self.fd
        mode = "live" if self.live else "replay"
        self.title = gui.add_markdown(f"### geol1 — {mode}\n{fd.source}")
        self.status_line = gui.add_markdown("", visible=False)
        self.notice = gui.add_markdown("", visible=False)
        self._recover = recover
        self.recover_button = gui.add_button(
            "Recover log (rewrite with index)", color="orange", visible=recover is not None
        )
        self.recover_note = gui.add_markdown("", visible=False)

        @self.recover_button.on_click
        def _(_: viser.GuiEvent) -> None:
            if self._recover is None:
                return
            self.recover_button.disabled = True
            try:
                msg = self._recover()
            except Exception as exc:  # shown, not raised: the replay keeps working
                msg = f"recovery failed: {exc}"
            self.recover_note.content = msg
            self.recover_note.visible = True
            self.recover_button.disabled = False

        with gui.add_folder("Transport"):
            self.time_text = gui.add_markdown("")
            span = max(fd.duration, 1e-3)
            self.slider = gui.add_slider("t [s]", 0.0, span, 0.01, 0.0 if not self.live else span)
            self.play_button = gui.add_button(
                "Play", icon=viser.Icon.PLAYER_PLAY, disabled=self.live
            )
            self.step_buttons = gui.add_button_group(
                "step", ("−1 s", "−1", "+1", "+1 s"), disabled=self.live
            )
            self.speed = gui.add_dropdown("speed", SPEEDS, initial_value="1×")
            self.loop = gui.add_checkbox("loop", False)
            self.follow_live = gui.add_checkbox(
                "follow newest sample", self.live, visible=self.live
            )
        with gui.add_folder("View"):
            self.follow_cam = gui.add_checkbox("follow camera", False)
            self.show_ghost = gui.add_checkbox("reference-model ghost", True)
            self.show_trails = gui.add_checkbox("trails", True)
        if commands is not None:
            with gui.add_folder("Commands"):
                commands.build(gui)
        with gui.add_folder("Summary"):
            self.summary_md = gui.add_markdown("")
        with gui.add_folder("Events"):
            self.events_md = gui.add_markdown("")
            self.event_jump = gui.add_dropdown("jump to", ("—",), initial_value="—")
        with gui.add_folder("STATUSTEXT"):
            self.status_md = gui.add_markdown("")

        @self.slider.on_update
        def _(ev: viser.GuiEvent) -> None:
            if ev.client is None:  # our own echo (FACTS.md)
                return
            if self.live:
                self.follow_live.value = False
            self.seek(self.fd.t_start + float(self.slider.value))

        @self.play_button.on_click
        def _(_: viser.GuiEvent) -> None:
            self.play(not self._playing)

        @self.step_buttons.on_click
        def _(ev: viser.GuiEvent) -> None:
            self.step(ev.target.value)

        @self.event_jump.on_update
        def _(ev: viser.GuiEvent) -> None:
            if ev.client is None:
                return
            v = self.event_jump.value
            if v != "—":
                i = int(v.split(".", 1)[0]) - 1  # options are "<n>. <t> s <kind>": unique
                if 0 <= i < len(self.fd.events):
                    self.seek(self.fd.events[i].t)

        @self.show_trails.on_update
        def _(_: viser.GuiEvent) -> None:
            for h in (self.trail, self.trail_d):
                if h is not None:
                    h.visible = self.show_trails.value

        self.plot_panel = gui.add_panel()
        self._plot_tab = self.plot_panel.add_tab("Plots")
        self.plots: dict[str, PlotView] = {}
        self.plot_panel.dock_right()
        self.plot_panel.set_width(470)
        gui.main_panel.dock_left()
        gui.main_panel.set_width(330)

    def step(self, what: str) -> None:
        """Transport steps: '−1 s', '−1', '+1', '+1 s' (one sample of the pose signal)."""
        with self._lock:
            t = self._t
            if what.endswith("s"):
                t += 1.0 if what.startswith("+") else -1.0
            else:
                ts = self.fd.sample_times()
                i = int(np.searchsorted(ts, t, side="left"))
                if what.startswith("+"):
                    j = int(np.searchsorted(ts, t, side="right"))
                    t = float(ts[min(j, len(ts) - 1)])
                else:
                    t = float(ts[max(i - 1, 0)])
            self._playing = False
        self._play_label(False)
        self.seek(t)

    def _apply_flight(self) -> None:
        """(Re)build everything that depends on the whole flight: plots, path, slider, panels."""
        fd = self.fd
        span = max(fd.duration, 1e-3)
        marks = tuple((round(e.t - fd.t_start, 2), e.kind[0].upper()) for e in fd.events[:24])
        self.slider.max = span
        set_slider_marks(self.slider, marks)
        grid = fd.plot_grid()
        rel = grid - fd.t_start
        existing = set(self.plots)
        t_rel = self._t - fd.t_start
        for spec in fd.plots():
            ys = tuple(fd.plot_data(spec, grid)[1:])
            data = plot_arrays(rel, ys)
            view = self.plots.get(spec.key)
            labels = tuple(s.label for s in spec.series)
            if view is not None and tuple(s.label for s in view.spec.series) == labels:
                view.spec, view.grid, view.ys = spec, rel, ys
                view.handle.data = data
            else:
                if view is not None:
                    view.handle.remove()
                series = (
                    {"label": "t [s]"},
                    *({"label": s.label, "stroke": s.color, "width": 1.5} for s in spec.series),
                )
                with self._plot_tab:
                    h = self.server.gui.add_uplot(
                        data,
                        series,
                        title=f"{spec.title}" + (f" [{spec.unit}]" if spec.unit else ""),
                        scales={"x": {"time": False}},
                        axes=playhead_axes(t_rel),
                        legend={"show": True, "live": False},
                        aspect=2.4,
                    )
                self.plots[spec.key] = PlotView(spec, h, rel, ys)
            existing.discard(spec.key)
        for key in existing:
            self.plots.pop(key).handle.remove()
        self._set_desired_path()
        self._update_summary()
        self._update_events()
        if self.live:
            self.title.content = f"### geol1 — live\n{fd.source}"
        if fd.notes:
            self.notice.content = "\n\n".join(f"⚠ {n}" for n in fd.notes)
            self.notice.visible = True

    def _update_summary(self) -> None:
        """Table-3 figures: over the whole log, and the run's own (summary.json: its metrics
        window excludes the start transient) when the log sits in a `geol1 sil` run directory."""
        s = self.fd.summary()
        rows = ["| figure (whole log) | mean | std | max |", "|---|---|---|---|"]
        for key, name in (("pos_err", "‖x − x_d‖ [m]"), ("psi", "Ψ")):
            if f"{key}_mean" in s:
                rows.append(
                    f"| {name} | {fig(s[key + '_mean'])} | {fig(s[key + '_std'])} "
                    f"| {fig(s[key + '_max'])} |"
                )
        run = self.fd.run_summary
        for key, name in (("pos_err", "‖x − x_d‖ [m]"), ("psi", "Ψ")):
            m, sd = run.get(f"{key}_mean"), run.get(f"{key}_std")
            if isinstance(m, (int, float)) and isinstance(sd, (int, float)):
                mx = run.get(f"{key}_max")
                mx_s = fig(mx) if isinstance(mx, (int, float)) else "—"
                rows.append(f"| {name}, run summary | {fig(m)} | {fig(sd)} | {mx_s} |")
        extra = [f"duration {s['duration_s']:.2f} s"]
        if "link_dropped" in s:
            extra.append(f"frames dropped or overwritten (GEOL1_LINK_STATS) {s['link_dropped']:.0f}")
        misses = [(k[len("deadline_misses_"):], v) for k, v in s.items() if k.startswith("deadline_misses_")]
        if misses:  # per process, as GEOL1_LOOP_TIMING counts them (QA: summed, unlabeled)
            extra.append("deadline misses (count) " + ", ".join(f"{p} {v:.0f}" for p, v in misses))
        ratios = [(p, run.get(k)) for p, k in (("plant", "deadline_miss_ratio"),
                                                ("onboard", "onboard_deadline_miss_ratio"))]
        ratios = [(p, r) for p, r in ratios if isinstance(r, (int, float))]
        if ratios:  # summary.json's figures are ratios of ticks
            extra.append("deadline miss ratio (run summary) "
                         + ", ".join(f"{p} {100 * r:.2g} %" for p, r in ratios))
        extra.append(f"failsafe events {s['failsafe_events']:.0f}")
        for k in ("scenario", "controller", "link"):
            if isinstance(run.get(k), str):
                extra.append(f"{k} {run[k]}")
        self.summary_md.content = (
            "\n".join(rows)
            + "\n\n"
            + " · ".join(extra)
            + "\n\nPaper, Table 3 (experiment, mean [std] of ‖x − x_d‖): hover 0.0182 [0.0132] with "
            "L1, 0.0152 [0.0118] without; circle 0.0126 [0.0120] with L1, 0.0250 [0.0220] without."
        )

    def _update_events(self) -> None:
        fd = self.fd
        if not fd.events:
            self.events_md.content = "no flight-state or failsafe events"
            return
        lines = [f"- `{e.t - fd.t_start:7.2f} s` {e.kind}: {e.text}" for e in fd.events[-30:]]
        self.events_md.content = "\n".join(lines)
        opts = (
            "—",
            *(f"{i + 1}. {e.t - fd.t_start:.2f} s {e.kind}" for i, e in enumerate(fd.events[:100])),
        )
        if tuple(self.event_jump.options) != opts:
            self.event_jump.options = opts

    def _draw_text(self, t: float) -> None:
        fd = self.fd
        sp = self.speed.value
        state = "live" if self.live else ("playing" if self._playing else "paused")
        self.time_text.content = (
            f"**{t - fd.t_start:.2f} s** / {fd.duration:.2f} s · {sp} · {state}"
        )
        n = sum(1 for e in fd.status if e.t <= t)
        if n != self._status_count:
            self._status_count = n
            shown = [e for e in fd.status if e.t <= t][-12:]
            if shown:
                self.status_md.content = "\n".join(
                    f"- `{e.t - fd.t_start:7.2f}` **{SEVERITY[min(max(e.severity, 0), 7)]}** {e.text}"
                    for e in shown
                )
            else:
                self.status_md.content = "no STATUSTEXT yet"

    def _draw_plots(self, t: float) -> None:
        t_rel = t - self.fd.t_start
        with self.server.atomic():
            for view in self.plots.values():
                view.handle.axes = playhead_axes(t_rel)

    # ------------------------------------------------------------------ render thread
    def _render_loop(self) -> None:
        self._last_tick = time.monotonic()
        self._scrubbed = True
        while not self._stop.is_set():
            self._wake.wait(1.0 / RENDER_HZ)
            self._wake.clear()
            try:
                self._render_once()
            except Exception as exc:  # keep serving; the error is printed once per kind
                import traceback

                traceback.print_exception(exc)
                time.sleep(0.2)

    def _render_once(self) -> None:
        now = time.monotonic()
        with self._lock:
            fd = self.fd
            if self._playing and not self.live:
                dt = (now - self._last_tick) * speed_of(self.speed.value)
                t = self._t + dt
                if t >= fd.t_end:
                    if self.loop.value:
                        t = fd.t_start + (t - fd.t_end) % max(fd.duration, 1e-3)
                    else:
                        t = fd.t_end
                        self._playing = False
                        self._play_label(False)
                self._t = t
            self._last_tick = now
            t = self._t
            version = self._flight_version
            scrubbed = self._scrubbed
            self._scrubbed = False
        if self._shown != (t, version):
            self._draw_scene(t)
            self.slider.value = round(t - fd.t_start, 2)
            self._shown = (t, version)
            self.render_count += 1
        moving = self._playing or self.live
        due = now - self._last_plot_wall >= (
            PLOT_PERIOD_PLAYING if moving and not scrubbed else 0.0
        )
        if self._plotted != (t, version) and due:
            if self._flight_dirty:
                with self._lock:
                    self._flight_dirty = False
                    self._apply_flight()
            self._draw_plots(t)
            if self.show_trails.value:
                self._set_trails(t)
            self._plotted = (t, version)
            self._last_plot_wall = now
            self.plot_count += 1
        if now - self._last_text_wall > 0.1 or not moving:
            self._draw_text(t)
            self._last_text_wall = now


class CommandPanel:
    """Arm / disarm / kill buttons for live mode; disabled with a visible reason without a key.

    ``send(name) -> str`` is called with "arm", "disarm" or "kill" and returns a result line.
    """

    def __init__(self, send: Callable[[str], str] | None, reason: str = "") -> None:
        self.send = send
        self.reason = reason
        self.buttons: dict[str, viser.GuiButtonHandle] = {}

    def build(self, gui: viser.GuiApi) -> None:
        enabled = self.send is not None
        self.note = gui.add_markdown(
            "signed commands: ready" if enabled else f"commands disabled: {self.reason}"
        )
        for name, color in (("arm", "green"), ("disarm", "gray"), ("kill", "red")):
            b = gui.add_button(
                name.upper(),
                color=color,
                disabled=not enabled,
                hint=None if enabled else self.reason,
            )
            self.buttons[name] = b

            def cb(_: viser.GuiEvent, name: str = name) -> None:
                if self.send is None:
                    return
                try:
                    self.note.content = self.send(name)
                except Exception as exc:
                    self.note.content = f"{name} failed: {exc}"

            b.on_click(cb)
