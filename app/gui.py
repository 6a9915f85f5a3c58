"""The viser GUI panel: the controls and the status panel.

Every callback is `async` (viser runs those in order on its event loop) and hands the work to
the `DemoApp` (app/server.py): the controller is only touched by the control thread. Values the
server writes back into a widget (a refused parameter, a scenario's defaults) fire the widget's
callback with no client; those events are ignored, so no feedback loop can start.
"""

from __future__ import annotations

import html
import math
import time

import numpy as np
from typing import TYPE_CHECKING

from jssa.geometry import OBSTACLE_ID_OFFSET, PERSON_STRIDE
from jssa.human import HUMAN_CAPSULE_NAMES

from jssa.dynamics import TAU

from .camera import FOLLOW, PRESETS
from .control import Applied, SafetyCounts, fmt_ms
from .inputs import MAX_PEOPLE
from .scene import (ACTIVE, AHEAD_COLOR, CAPSULE_COLOR, CRITICAL, NOMINAL_COLOR, PAIR_IDLE, PEDESTAL_COLOR, SHIRTS,
                    SKIN, TABLE_COLOR, TROUSERS)
from .world import ALGORITHMS, GUARD_BY_LABEL, GUARD_LABEL, TASK_LABEL, shipped_scenarios

if TYPE_CHECKING:  # pragma: no cover
    from .server import DemoApp

RECORD_START = "Start recording"
RECORD_STOP = "Stop recording"
ADD_PERSON = "Add person"
REMOVE_PERSON = "Remove person"
RESET_VIEW = "Reset view"
VIEWS = (*PRESETS, FOLLOW)
PLOT_SECONDS = 10.0
PLOT_POINTS = 100
PLOT_PERIOD = 1.0
"""How often the page's plot is redrawn (s): a browser drawing the scene in software WebGL falls
behind for good when the chart is redrawn at the status panel's rate as well."""
PLOT_TITLE = "d and phi, last 10 s"
FANUC_YELLOW = (245, 194, 33)


def _css(rgb) -> str:
    return "#%02x%02x%02x" % tuple(int(c) for c in rgb)


LEGEND = [  # (colour, what it is)
    (FANUC_YELLOW, "the arm"),
    (AHEAD_COLOR, "the arm 0.4 s ahead (commanded, faint) and the tool's path"),
    (NOMINAL_COLOR, "the tool's path without the filter (while it acts)"),
    (PAIR_IDLE, "critical pair, filter idle"),
    (CRITICAL, "critical capsule, filter idle"),
    (ACTIVE, "critical pair and capsules, filter acting"),
    (SHIRTS[0], "person 1 (shirt)"),
    (SHIRTS[1], "person 2"),
    (SHIRTS[2], "person 3"),
    (SKIN, "skin"),
    (TROUSERS, "trousers"),
    (CAPSULE_COLOR, "robot capsules (View: show)"),
    (TABLE_COLOR, "obstacles (table)"),
    (PEDESTAL_COLOR, "pedestal"),
]


def legend_html() -> str:
    rows = "".join(
        f'<div style="display:flex;align-items:center;margin:1px 0" data-legend="{html.escape(text)}">'
        f'<span style="display:inline-block;width:0.9em;height:0.9em;margin-right:0.5em;border-radius:2px;'
        f'background:{_css(rgb)};flex:none"></span><span>{html.escape(text)}</span></div>'
        for rgb, text in LEGEND)
    return f'<div class="jssa-legend" style="font-size:0.85em;line-height:1.25">{rows}</div>'


def _from_client(event) -> bool:
    return event.client_id is not None


class DemoGui:
    def __init__(self, server, app: "DemoApp"):
        self.server = server
        self.app = app
        gui = server.gui
        gui.configure_theme(control_width="medium", show_share_button=False, brand_color=(245, 194, 33))

        with gui.add_folder("Status"):
            self.status = gui.add_markdown("starting ...")
            self.link = gui.add_html("")
        with gui.add_folder("Plot"):
            self.plot = gui.add_uplot(
                self._plot_data(), (
                    {"label": "t (s)"},
                    {"label": "d (m)", "stroke": "#1e1e1e", "width": 2, "scale": "m"},
                    {"label": "d_min", "stroke": "#dc1e1e", "dash": [6, 4], "width": 1, "scale": "m"},
                    {"label": "phi", "stroke": "#e67700", "width": 1.5, "scale": "phi"},
                ),
                title=PLOT_TITLE,
                scales={"x": {"time": False}, "m": {"auto": True}, "phi": {"auto": True}},
                axes=({"label": "s"}, {"scale": "m", "label": "m", "size": 44},
                      {"scale": "phi", "side": 1, "label": "phi", "size": 44, "grid": {"show": False}}),
                legend={"show": True, "live": False},
                aspect=1.6)
            self._plot_seq, self._plot_at = None, -math.inf
        applied = app.applied
        with gui.add_folder("Safety"):
            self.algorithm = gui.add_dropdown("algorithm", ALGORITHMS, initial_value=applied.algorithm)
            p = applied.params
            self.lambda1 = gui.add_number("lambda1 (s)", p.lambda1, step=0.1,
                                          hint="coefficient of d-dot in the safety index (6)")
            self.lambda2 = gui.add_number("lambda2 (s^2)", p.lambda2, step=0.1,
                                          hint="coefficient of d-ddot; 1 + lambda1 s + lambda2 s^2 needs negative real roots")
            self.d_min = gui.add_number("d_min (m)", p.d_min, step=0.01, hint="safety margin (m)")
            self.guard = gui.add_dropdown("jssa guards", tuple(GUARD_LABEL.values()), initial_value=GUARD_LABEL[applied.mode],
                                          hint="the guard: a row for every pair that means something and a braking "
                                               "shield; or the paper's filter (--paper) on its critical pair or on "
                                               "every pair within 0.5 m")
            self.safety_msg = gui.add_markdown("")
        with gui.add_folder("Task"):
            self.task = gui.add_dropdown("task", app.task_labels, initial_value=TASK_LABEL.get(applied.task, "home"))
            self.pause = gui.add_button("Pause")
            self.reset = gui.add_button("Reset (arm home, human back)")
        with gui.add_folder("People"):
            self.add_person = gui.add_button(ADD_PERSON, hint=f"another person with their own gizmos (at most {MAX_PEOPLE})")
            self.remove_person = gui.add_button(REMOVE_PERSON, hint="the last person added leaves")
            self.people_msg = gui.add_markdown("")
        with gui.add_folder("Scenario"):
            names = shipped_scenarios()
            self.scenario = gui.add_dropdown("shipped", names, initial_value=names[0] if names else "")
            self.play = gui.add_button("Play (a drag takes over)")
        with gui.add_folder("Recording"):
            self.record = gui.add_button(RECORD_START)
            self.record_msg = gui.add_markdown("not recording")
        with gui.add_folder("View"):
            self.views = gui.add_button_group("camera", VIEWS,
                                             hint="front, side, top: fixed views; follow pair: the camera looks "
                                                  "at the critical pair as it moves (drag to orbit)")
            self.reset_view = gui.add_button(RESET_VIEW, hint="the initial view (the camera stays above the floor)")
            self.capsules = gui.add_checkbox("show robot capsules", app.scene_view.show_capsules)
            self.ahead = gui.add_checkbox("show the path ahead", app.scene_view.show_ahead,
                                          hint="the arm 0.4 s ahead with the jerk it is commanded, faint, and "
                                               "the tool's path; grey: the tool's path without the filter")
        with gui.add_folder("Legend"):
            self.legend = gui.add_html(legend_html())

        self.algorithm.on_update(self._on_safety)
        self.lambda1.on_update(self._on_safety)
        self.lambda2.on_update(self._on_safety)
        self.d_min.on_update(self._on_safety)
        self.guard.on_update(self._on_safety)
        self.task.on_update(self._on_task)
        self.add_person.on_click(self._on_add_person)
        self.remove_person.on_click(self._on_remove_person)
        self.show_people()
        self.pause.on_click(self._on_pause)
        self.reset.on_click(self._on_reset)
        self.play.on_click(self._on_play)
        self.record.on_click(self._on_record)
        self.capsules.on_update(self._on_capsules)
        self.ahead.on_update(self._on_ahead)
        self.views.on_click(self._on_view)
        self.reset_view.on_click(self._on_reset_view)

    # ---- callbacks ---------------------------------------------------------------------------
    async def _on_safety(self, event) -> None:
        if not _from_client(event):
            return
        target = event.target
        key = {id(self.algorithm): "algorithm", id(self.lambda1): "lambda1", id(self.lambda2): "lambda2",
               id(self.d_min): "d_min", id(self.guard): "constraints"}[id(target)]
        value = target.value
        if key == "constraints":  # the label a browser shows -> single | all (anything else is refused)
            value = GUARD_BY_LABEL.get(value, value)
        ok, message = await self.app.change_safety(key, value)
        self.safety_msg.content = message
        if not ok:
            self.show_safety()  # put the refused widget back to the applied value

    async def _on_task(self, event) -> None:
        if not _from_client(event):
            return
        async with self.app.gui_lock:
            ok, message = await self.app.set_task(self.task.value)
            if not ok:
                self.task.value = TASK_LABEL.get(self.app.applied.task, "home")
            self.safety_msg.content = message

    async def _on_add_person(self, event) -> None:
        async with self.app.gui_lock:
            self.people_msg.content = "adding a person (the arm comes to rest first) ..."
            ok, message = await self.app.add_person()
            self.people_msg.content = message
            self.show_people()

    async def _on_remove_person(self, event) -> None:
        async with self.app.gui_lock:
            ok, message = await self.app.remove_person()
            self.people_msg.content = message
            self.show_people()

    async def _on_pause(self, event) -> None:
        async with self.app.gui_lock:
            paused = await self.app.toggle_pause()
            self.pause.label = "Resume" if paused else "Pause"

    async def _on_reset(self, event) -> None:
        async with self.app.gui_lock:
            refused = await self.app.reset()
            if refused:
                self.safety_msg.content = refused
            else:
                self.pause.label = "Pause"

    async def _on_play(self, event) -> None:
        async with self.app.gui_lock:
            ok, message = await self.app.play(self.scenario.value)
            self.safety_msg.content = message
            self.show_safety()
            self.task.value = TASK_LABEL.get(self.app.applied.task, "home")
            self.pause.label = "Pause"
            self.show_people()

    async def _on_record(self, event) -> None:
        async with self.app.gui_lock:
            if self.app.recording_active:
                ok, message = await self.app.stop_recording()
            else:
                ok, message = await self.app.start_recording()
            self.show_recording(self.app.recording_active, message)

    async def _on_capsules(self, event) -> None:
        self.app.scene_view.set_show_capsules(bool(self.capsules.value))

    async def _on_ahead(self, event) -> None:
        self.app.scene_view.set_show_ahead(bool(self.ahead.value))

    async def _on_view(self, event) -> None:
        if event.client is not None:
            self.app.scene_view.camera.view(event.client, str(event.target.value))

    async def _on_reset_view(self, event) -> None:
        if event.client is not None:
            self.app.scene_view.camera.view(event.client, "reset")

    # ---- from the server ---------------------------------------------------------------------
    def show_safety(self) -> None:
        """Put the widgets at the applied values (their callbacks see no client: ignored)."""
        a = self.app.applied
        self.algorithm.value = a.algorithm
        self.lambda1.value = float(a.params.lambda1)
        self.lambda2.value = float(a.params.lambda2)
        self.d_min.value = float(a.params.d_min)
        self.guard.value = GUARD_LABEL[a.mode]

    def show_people(self) -> None:
        """Enable Add / Remove person as the number of people allows."""
        n = len(self.app.people)
        self.add_person.disabled = n >= MAX_PEOPLE
        self.remove_person.disabled = n <= 1

    def show_recording(self, active: bool, message: str) -> None:
        self._record_label(active)
        self.record_msg.content = message

    def _record_label(self, active: bool) -> None:
        label = RECORD_STOP if active else RECORD_START
        if self.record.label != label:
            self.record.label = label

    def set_viewer_link(self, url: str | None) -> None:
        if url:
            u = html.escape(url, quote=True)
            self.link.content = (f'<p style="margin:0.2em 0 0.6em 0;font-size:0.9em"><a href="{u}" target="_blank" '
                                 'rel="noopener">open the rerun viewer (live plots)</a></p>')
        else:
            self.link.content = ('<p style="margin:0.2em 0 0.6em 0;font-size:0.85em;color:#666">'
                                 "rerun live stream off (--no-rerun); recordings still work</p>")

    def refresh_status(self) -> None:
        """The status panel (called by the scene thread, a few times a second)."""
        text = status_markdown(self.app)
        if text != self.status.content:
            self.status.content = text
        self._record_label(self.app.recording_active)
        self.refresh_plot()

    def _plot_data(self, rows=None) -> tuple:
        """(seconds before the latest sample, d, d_min, phi) of the scene's history (`rows`, or
        the scene's own)."""
        if rows is None:
            view = getattr(self.app, "scene_view", None)
            rows = view.history_rows() if view is not None else []
        if not rows:
            return (np.array([-PLOT_SECONDS, 0.0]), np.full(2, np.nan), np.full(2, np.nan), np.full(2, np.nan))
        a = np.array(rows, dtype=float)
        t = (a[:, 0] - a[-1, 0]) * TAU
        keep = t >= -PLOT_SECONDS
        a, t = a[keep], t[keep]
        if len(t) > PLOT_POINTS:  # every k-th sample, the latest kept
            idx = np.arange(len(t) - 1, -1, -math.ceil(len(t) / PLOT_POINTS))[::-1]
            a, t = a[idx], t[idx]
        # (uPlot takes NaN for a gap; an infinite value, phi far from everyone, would hang its axes)
        a[~np.isfinite(a)] = np.nan
        return (t, a[:, 1], a[:, 3], a[:, 2])

    def refresh_plot(self) -> None:
        """The page's plot of d, d_min and phi (the scene thread, with the status)."""
        rows = self.app.scene_view.history_rows()
        seq = rows[-1][0] if rows else None
        now = time.monotonic()
        if seq == self._plot_seq or now - self._plot_at < PLOT_PERIOD:
            return
        self._plot_seq, self._plot_at = seq, now
        self.plot.data = self._plot_data(rows)


def _num(v, fmt: str = ".3f") -> str:
    return "-" if v is None or not math.isfinite(v) else format(v, fmt)


def agent_name(agent_id: int) -> str:
    """'person 2 head (agent 11)', 'obstacle 1 (agent 100)'."""
    if agent_id >= OBSTACLE_ID_OFFSET:
        return f"obstacle {agent_id - OBSTACLE_ID_OFFSET + 1} (agent {agent_id})"
    person, capsule = divmod(agent_id - 1, PERSON_STRIDE)
    part = HUMAN_CAPSULE_NAMES[capsule] if capsule < len(HUMAN_CAPSULE_NAMES) else f"capsule {capsule + 1}"
    return f"person {person + 1} {part} (agent {agent_id})"


def closest_person(agent_id: int) -> int | None:
    """The person (1, 2, ...) an agent id belongs to; None for an obstacle."""
    return None if agent_id >= OBSTACLE_ID_OFFSET else (agent_id - 1) // PERSON_STRIDE + 1


def _pose_text(pose, playing: bool, tracking: str | None = None) -> str:
    """`tracking`: None (not tracked), else "tracked" or "tracking lost" (shown after the pose)."""
    return (f"x {pose.x:.3f} m, y {pose.y:.3f} m, heading {math.degrees(pose.yaw):.1f} deg"
            + (" (playing)" if playing else "") + (f" ({tracking})" if tracking else ""))


def _tracking(human) -> str | None:
    if not human.tracked:
        return None
    return f'<span style="{ALARM_STYLE}">tracking lost</span>' if human.tracking_lost else "tracked"


def _hand_text(pose) -> str:
    return "-" if pose.right_hand is None else "x {:.3f}, y {:.3f}, z {:.3f} m".format(*(float(v) for v in pose.right_hand))


ALARM_STYLE = "color:#e03131;font-weight:bold"
"""How the status panel shows a robot-caused tick below d_min (red, bold)."""


def _violations_text(n: SafetyCounts) -> str:
    """The ticks below d_min by cause; red and bold once the robot caused one."""
    robot = f"{n.robot_caused} robot-caused"
    if n.robot_caused:
        robot = f'<span style="{ALARM_STYLE}">{robot}</span>'
    return f"{robot}, {n.human_caused} human-caused ticks"


def applied_text(a: Applied) -> str:
    """The status panel's "applied" row: what the running controller applies."""
    p = a.params
    return (f"{a.algorithm}, lambda1 {p.lambda1:g}, lambda2 {p.lambda2:g}, d_min {p.d_min:g}, "
            f"task {TASK_LABEL.get(a.task, a.task)}" + (f", {GUARD_LABEL[a.mode]}" if a.algorithm == "jssa" else ""))


def status_markdown(app: "DemoApp") -> str:
    """The status panel as a markdown table (the headless tests read it too)."""
    st = app.loop.stats()  # (first: when it says paused, the tick read next is the last one)
    rec = app.loop.latest
    people = list(app.people)
    rows = []
    if rec is not None:
        t, n = rec.tick, rec.counts
        rows += [
            ("distance", f"{t.d:.3f} m"),
            ("phi", f"{t.phi:.4f}"),
            ("safe control", "**ACTIVE**" if t.active else "idle"),
            ("min distance", f"{_num(n.min_distance)} m"),
            ("below d_min", _violations_text(n)),
            ("active switches", f"{n.switches}"),
            ("infeasible ticks", f"{rec.infeasible}"),
            ("critical pair", f"robot link {t.pair.robot_link} - {agent_name(t.pair.agent_id)}"),
        ]
    else:
        rows.append(("distance", "-"))
    closest = closest_person(rec.tick.pair.agent_id) if rec is not None else None
    rows.append(("people", f"{len(people)}" + (f", closest: person {closest}" if closest and len(people) > 1 else "")))
    rows += [
        ("step time", f"{fmt_ms(st.step_mean_ms)} ms (max {fmt_ms(st.step_max_ms)})"),
        ("loop period", f"{fmt_ms(st.period_mean_ms)} ms (max {fmt_ms(st.period_max_ms)})"),
        ("lateness", f"max {fmt_ms(st.lateness_max_ms)} ms (p99 {fmt_ms(st.lateness_p99_ms)})"),
        ("overruns / missed", f"{st.overruns} / {st.missed}"),
        ("loop", st.state + (f": {st.error}" if st.error else "")),
    ]
    if app.streaming:  # --stream-motion: the link to the controller
        rows.append(("stream motion", app.loop.link_text()))
    for i, human in enumerate(people):
        pose, n = human.pose(), "" if i == 0 else f" {i + 1}"
        rows += [(f"human{n}", _pose_text(pose, human.playing, _tracking(human))), (f"hand{n}", _hand_text(pose))]
    receiver = getattr(app, "receiver", None)
    if receiver is not None:
        rows.append(("human frames", f"UDP {receiver.host}:{receiver.port}: {receiver.summary()}"))
    rows += [
        ("refused input", app.people.count_summary()),
        ("robot", app.robot_label),
        ("applied", applied_text(app.loop.applied)),
        ("ticks", f"{st.ticks}"),
    ]
    if rec is not None and rec.planner_error:
        rows.append(("planner", rec.planner_error.replace("|", "/")))
    if app.publisher.dropped:
        rows.append(("rerun dropped", f"{app.publisher.dropped} ticks"))
    return "| | |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows)
