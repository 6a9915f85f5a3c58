"""The viser GUI panel: the controls and the status panel.

Every callback is `async` (viser runs those in order on its event loop) and hands the work to
the `DemoApp` (app/server.py): the controller is only touched by the control thread. Values the
server writes back into a widget (a refused parameter, a scenario's defaults) fire the widget's
callback with no client; those events are ignored, so no feedback loop can start.
"""

from __future__ import annotations

import html
import math
from typing import TYPE_CHECKING

from jssa.geometry import OBSTACLE_ID_OFFSET, PERSON_STRIDE
from jssa.human import HUMAN_CAPSULE_NAMES

from .control import SafetyCounts, fmt_ms
from .inputs import MAX_PEOPLE
from .world import ALGORITHMS, GUARD_BY_LABEL, GUARD_LABEL, TASK_LABEL, shipped_scenarios

if TYPE_CHECKING:  # pragma: no cover
    from .server import DemoApp

RECORD_START = "Start recording"
RECORD_STOP = "Stop recording"
ADD_PERSON = "Add person"
REMOVE_PERSON = "Remove person"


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
        with gui.add_folder("Safety"):
            self.algorithm = gui.add_dropdown("algorithm", ALGORITHMS, initial_value=app.algorithm)
            p = app.params
            self.lambda1 = gui.add_number("lambda1 (s)", p.lambda1, step=0.1,
                                          hint="coefficient of d-dot in the safety index (6)")
            self.lambda2 = gui.add_number("lambda2 (s^2)", p.lambda2, step=0.1,
                                          hint="coefficient of d-ddot; 1 + lambda1 s + lambda2 s^2 needs negative real roots")
            self.d_min = gui.add_number("d_min (m)", p.d_min, step=0.01, hint="safety margin (m)")
            self.guard = gui.add_dropdown("jssa guards", tuple(GUARD_LABEL.values()), initial_value=GUARD_LABEL[app.constraints],
                                          hint="the guard: a row for every pair that means something and a braking "
                                               "shield; or the paper's filter (--paper) on its critical pair or on "
                                               "every pair within 0.5 m")
            self.safety_msg = gui.add_markdown("")
        with gui.add_folder("Task"):
            self.task = gui.add_dropdown("task", app.task_labels, initial_value=TASK_LABEL.get(app.task, "home"))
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
        with gui.add_folder("View", expand_by_default=False):
            self.capsules = gui.add_checkbox("show robot capsules", app.scene_view.show_capsules)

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
                self.task.value = TASK_LABEL.get(self.app.task, "home")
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
            await self.app.reset()
            self.pause.label = "Pause"

    async def _on_play(self, event) -> None:
        async with self.app.gui_lock:
            ok, message = await self.app.play(self.scenario.value)
            self.safety_msg.content = message
            self.show_safety()
            self.task.value = TASK_LABEL.get(self.app.task, "home")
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

    # ---- from the server ---------------------------------------------------------------------
    def show_safety(self) -> None:
        """Put the widgets at the applied values (their callbacks see no client: ignored)."""
        app = self.app
        self.algorithm.value = app.algorithm
        self.lambda1.value = float(app.params.lambda1)
        self.lambda2.value = float(app.params.lambda2)
        self.d_min.value = float(app.params.d_min)
        self.guard.value = GUARD_LABEL[app.constraints]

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


def _pose_text(pose, playing: bool) -> str:
    return (f"x {pose.x:.3f} m, y {pose.y:.3f} m, heading {math.degrees(pose.yaw):.1f} deg"
            + (" (playing)" if playing else ""))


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
    for i, human in enumerate(people):
        pose, n = human.pose(), "" if i == 0 else f" {i + 1}"
        rows += [(f"human{n}", _pose_text(pose, human.playing)), (f"hand{n}", _hand_text(pose))]
    rows += [
        ("refused input", app.people.count_summary()),
        ("robot", app.robot_label),
        ("applied", f"{app.algorithm}, lambda1 {app.params.lambda1:g}, lambda2 {app.params.lambda2:g}, "
                    f"d_min {app.params.d_min:g}, task {TASK_LABEL.get(app.task, app.task)}"
                    + (f", {GUARD_LABEL[app.constraints]}" if app.algorithm == "jssa" else "")),
        ("ticks", f"{st.ticks}"),
    ]
    if rec is not None and rec.planner_error:
        rows.append(("planner", rec.planner_error.replace("|", "/")))
    if app.publisher.dropped:
        rows.append(("rerun dropped", f"{app.publisher.dropped} ticks"))
    return "| | |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows)
