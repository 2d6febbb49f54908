"""A group everywhere the single vehicle goes in real time: the slave process flies every
vehicle at 1 kHz and publishes each one's state on its own key (through the hub's access
control), a recorded group operator replays to the same goals with every vehicle on its own
pad, the session holds a channel per vehicle, and `report` draws every vehicle. Real
processes, real zenoh sessions on loopback; the web UI's group readout and scene."""

from __future__ import annotations

import json
import math
import re
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from channel.control import SlaveStatus, record_decoder
from channel.keys import VEHICLE_STATE_KEYS, Keys
from channel.security import PUBLISHES, RATE_LIMITS_HZ, TELEOP_KEYS, Role, access_control
from channel.transport import open_session, subscribe_latest
from channel.wire import VehicleState, decode_vehicle_state
from core.modes import MAX_VEHICLES
from tests.test_realtime import ENV, QT, Stack, assert_ran, free_port

GROUP = "group-task"


def state(p: tuple[float, float, float], v=(0.0, 0.0, 0.0)) -> VehicleState:
    return VehicleState(p, v, (1.0, 0.0, 0.0, 0.0), p, 0.8, 7.8, 0, 0.0)


def test_each_vehicle_of_a_group_has_its_own_key_which_only_the_slave_may_publish(tmp_path):
    """vehicles[k] (k >= 1) on slave/vehicles/<k>/state, vehicles[0] on slave/state; the
    keys are the slave's in the hub's access control, size-limited as teleoperation keys
    and rate-limited as the state is; an index outside the group's limit is refused."""
    keys = Keys("quadteleop/lab")
    assert keys.vehicle_state(3) == "quadteleop/lab/slave/vehicles/3/state"
    assert len(VEHICLE_STATE_KEYS) == MAX_VEHICLES - 1
    for bad in (0, MAX_VEHICLES, -1):
        with pytest.raises(ValueError, match="vehicle index"):
            keys.vehicle_state(bad)
    for key in VEHICLE_STATE_KEYS:
        assert key in PUBLISHES[Role.SLAVE] and key in TELEOP_KEYS
        assert RATE_LIMITS_HZ[key] == RATE_LIMITS_HZ["slave/state"]
        assert all(key not in PUBLISHES[r] for r in Role if r != Role.SLAVE)
    from channel.security import create_credentials, read_credentials

    creds = read_credentials(create_credentials(tmp_path))
    acl = access_control("quadteleop/lab", creds, False)
    slave_rule = next(r for r in acl["rules"] if r["id"] == "publish-slave")  # type: ignore[index]
    assert "quadteleop/lab/slave/vehicles/15/state" in slave_rule["key_exprs"]
    webui_rule = next(r for r in acl["rules"] if r["id"] == "publish-webui")  # type: ignore[index]
    assert not any("vehicles" in k for k in webui_rule["key_exprs"])


def test_the_fleet_gives_the_centre_and_the_least_distance_and_clearance_now():
    from webui.fleet import Fleet
    from webui.world import Obstacle

    fleet = Fleet(3)
    assert fleet.centre() is None and fleet.least_distance_m() is None
    fleet.put(0, state((0.0, 0.0, -1.0), (0.3, 0.0, 0.0)))
    fleet.put(1, state((0.0, 0.9, -1.0)))
    assert fleet.centre() is None  # not every vehicle heard
    fleet.put(2, state((1.2, 0.0, -1.0), (0.0, 0.6, 0.0)))
    p, v = fleet.centre()  # type: ignore[misc]
    assert p == pytest.approx((0.4, 0.3, -1.0)) and v == pytest.approx((0.1, 0.2, 0.0))
    assert fleet.least_distance_m() == pytest.approx(0.9)
    column = Obstacle("column", (2.0, 0.0, 0.0), 0.3, 0.65)
    assert fleet.least_clearance_m([column]) == pytest.approx(0.5)  # vehicles[2]: 0.8 - 0.3
    assert fleet.least_clearance_m([]) is None


def test_the_readout_of_a_group_names_the_centre_the_closest_pair_and_the_formation():
    from webui.hud import GroupReadout, hud_markdown

    md = hud_markdown(
        x=(0.4, 0.3, -1.0), v=(0.1, 0.2, 0.0), obstacles=(), force_N=(0.0, 0.0, 0.0),
        energy_J=0.1, delay_ms=35.0, loss=0.0, timer_s=3.0, goals=None,
        group=GroupReadout(4, 0.712, 0.608, 0.0182, 0.26),
    )  # fmt: skip
    assert "**formation centre** N +0.40 m · E +0.30 m" in md
    assert "**group** 4 vehicles · **closest pair** 0.71 m now, 0.61 m least" in md
    assert "**formation error** 18 mm RMS" in md
    assert "**to obstacle** 0.26 m" in md  # the least of any vehicle's, not the centre's
    alone = hud_markdown(
        x=(0.4, 0.3, -1.0), v=None, obstacles=(), force_N=None, energy_J=None, delay_ms=None,
        loss=None, timer_s=None, goals=None,
    )  # fmt: skip
    assert "**position**" in alone and "group" not in alone


def test_the_web_ui_world_and_scene_hold_every_vehicle_of_a_group():
    """The world of group-task holds its four starts (start: their centroid); the scene
    draws four airframes, each labelled, with their VPs, and the formation's centre; the
    camera's overview frames every start as well as every pad."""
    import viser

    from quadteleop.commands.common import load_scenario
    from webui.scene import Scene, arena_bounds, camera_view, console_layout
    from webui.world import world_from_dict
    from world.scenario import scenario_to_dict

    scn = load_scenario(GROUP)
    world = world_from_dict(scenario_to_dict(scn))
    starts = [v.start for v in scn.vehicles]
    assert world.vehicles == 4 and world.starts_m == tuple(starts)
    assert world.start_m == pytest.approx(tuple(np.mean(starts, axis=0)))
    n0, n1, e0, e1 = arena_bounds(world)
    assert all(n0 <= s[0] <= n1 and e0 <= s[1] <= e1 for s in starts)
    view = camera_view(world, "overview")
    assert view.position_m[0] < min(s[0] for s in starts)  # from south of every start
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        scene = Scene(server, world, console_layout(world))
        assert len(scene.bodies) == 4 and scene.centre is not None
        for k, body in enumerate(scene.bodies):
            assert tuple(body.frame.position) == pytest.approx(starts[k])
        scene.show_vehicle(state((0.5, 0.5, -1.2)), 3)
        assert tuple(scene.bodies[3].frame.position) == pytest.approx((0.5, 0.5, -1.2))
        # its VP where the state puts it (a sibling node, not a child of vehicles[0]'s VP)
        assert tuple(scene.bodies[3].vp.position) == pytest.approx((0.5, 0.5, -1.2))
        assert scene.bodies[3].vp.name == "/vps/3" and scene.bodies[0].vp.name == "/vp"
        assert tuple(scene.bodies[0].frame.position) == pytest.approx(starts[0])
        scene.show_centre((0.1, 0.2, -1.0))
        assert tuple(scene.centre.position) == pytest.approx((0.1, 0.2, -1.0))
    finally:
        server.stop()
    alone = world_from_dict(scenario_to_dict(load_scenario("paper-task")))
    assert alone.vehicles == 1 and alone.starts_m == ()


TRIO = """
name = "trio"
channel = "none"
[slave]
eta = 5.0
[group]
avoid_gain = 400.0
avoid_distance_m = 0.6
formation_gain = 2.0
separation_m = 0.15
[[vehicles]]
start = [0.0, -0.8, -1.0]
offset = [0.0, -0.8, 0.0]
[[vehicles]]
start = [0.0, 0.0, -1.2]
offset = [0.0, 0.0, 0.0]
[[vehicles]]
start = [0.0, 0.8, -1.0]
offset = [0.0, 0.8, 0.0]
"""


@pytest.mark.realtime
def test_the_slave_process_flies_every_vehicle_and_publishes_each_ones_state(tmp_path):
    """The slave with a group of three in the air, and the hub's authentication and access
    control: every vehicle's state arrives on its own key, at its own start; the status counts
    the group and its least distance; with no master the group hovers, then lands every
    vehicle, none closer to another than the avoidance keeps them (separation_m)."""
    from channel.security import Security, create_credentials

    creds = create_credentials(tmp_path / "creds")
    stack = Stack(tmp_path)
    try:
        stack.relay("none", "--auth", str(creds))
        trio = tmp_path / "trio.toml"
        trio.write_text(TRIO)
        stack.slave(
            "--scenario", str(trio), "--auth", str(creds), "--hover-after", "1", "--land-after", "3"
        )
        from channel.transport import TransportConfig

        cfg = TransportConfig(
            connect=(stack.endpoint,), security=Security(Role.MONITOR, credentials=creds)
        )
        from quadteleop.commands.common import load_scenario

        scn = load_scenario(str(trio))
        with open_session(cfg) as session:
            k = cfg.keys
            slots = [subscribe_latest(session, k.slave_state, decode_vehicle_state)] + [
                subscribe_latest(session, k.vehicle_state(i), decode_vehicle_state)
                for i in range(1, 3)
            ]
            status = subscribe_latest(session, k.slave_status, record_decoder((SlaveStatus,)))
            for i, slot in enumerate(slots):
                assert slot.wait(timeout_s=30.0), (i, stack.stderr("slave"))
                p = slot.get().body.p_world_m
                assert math.dist(p, scn.vehicles[i].start) < 0.05, (i, p)
            assert status.wait_for(lambda m: m.body.vehicles == 3, timeout_s=10.0)

            def landed(first: object) -> bool:  # (slot 0's message; the others' newest)
                got = [first] + [s.get() for s in slots[1:]]
                return all(g is not None and g.body.p_world_m[2] > -0.05 for g in got)  # type: ignore[attr-defined]

            assert slots[0].wait_for(landed, timeout_s=60.0), [s.get() for s in slots]
            body = status.get().body
            assert body.failsafe_land_s is not None  # no master: the failsafe landed them
            assert body.vehicle_distance_min_m is not None
            assert body.vehicle_distance_min_m > scn.group.separation_m
            assert body.timing.ticks > 3000
        took = stack.stop()
        assert all(t < 5.0 for t in took.values()), took
    finally:
        stack.stop()


@pytest.mark.realtime
@pytest.mark.slow
def test_a_recorded_group_operator_lands_every_vehicle_in_real_time(tmp_path):
    """group-task's scripted operator recorded in virtual time, replayed through the real
    processes: the same goals, every vehicle on its own pad, no two closer than the
    avoidance keeps them; the MCAP session holds a channel per vehicle, replays in virtual
    time to the same goals, and its report draws every vehicle."""
    rec = tmp_path / "group.csv"
    vt = subprocess.run(
        [*QT, "sim", "teleop", "--scenario", GROUP, "--record", str(rec), "--json"],
        capture_output=True, text=True, timeout=900, env=ENV,
    )  # fmt: skip
    assert vt.returncode == 0, vt.stderr
    virtual = json.loads(vt.stdout)
    assert virtual["task_completed"] and virtual["vehicles_on_their_pads"] == 4
    session = tmp_path / "group.mcap"
    for _attempt in range(3):  # a run whose master fell behind (a loaded machine) is run again
        session.unlink(missing_ok=True)
        rt = subprocess.run(
            [*QT, "run", "--headless", "--replay", str(rec), "--zenoh-port", str(free_port()),
             "--record-mcap", str(session)],
            capture_output=True, text=True, timeout=900, env=ENV,
        )  # fmt: skip
        assert_ran(rt)
        real = json.loads(rt.stdout)
        # whatever the timing, no two vehicles closer than group-task's separation_m, and
        # every vehicle clear of the columns
        assert real["vehicle_distance_min_m"] > 0.15 and real["min_clearance_m"] > 0.0, real
        if rt.returncode == 0:
            break
    assert rt.returncode == 0, f"the master fell behind in all three runs: {rt.stderr[-300:]}"
    assert real["task_completed"], (real, rt.stderr[-2000:])
    assert real["goals_reached"] == virtual["goals_reached"]
    assert real["vehicles"] == 4 and real["vehicles_on_their_pads"] == 4
    assert real["task_time_s"] == pytest.approx(virtual["task_time_s"], abs=3.0)

    from mcap.reader import make_reader

    with open(session, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    counts = {
        summary.channels[cid].topic: n
        for cid, n in summary.statistics.channel_message_counts.items()
    }
    for topic in ("/slave/state", *(f"/{k}" for k in VEHICLE_STATE_KEYS[:3])):
        assert counts.get(topic, 0) > 30 * virtual["task_time_s"], (topic, counts)
    assert "/" + VEHICLE_STATE_KEYS[3] not in counts  # four vehicles, four channels
    replay = subprocess.run(
        [*QT, "replay", str(session), "--json"], capture_output=True, text=True, timeout=900,
        env=ENV,
    )  # fmt: skip
    assert replay.returncode == 0, replay.stderr
    again = json.loads(replay.stdout)
    assert again["goals_reached"] == virtual["goals_reached"] and again["task_completed"]
    report = subprocess.run(
        [*QT, "report", str(session), "--out", str(tmp_path / "report"), "--json"],
        capture_output=True, text=True, timeout=900, env=ENV,
    )  # fmt: skip
    assert report.returncode == 0, report.stderr
    got = json.loads(report.stdout)
    assert got["goals_reached"] == virtual["goals_reached"] and got["task_done"]
    assert list((tmp_path / "report").glob("*path3d.png"))


def test_a_group_session_missing_a_vehicles_states_is_one_line_naming_it(tmp_path):
    """`report` of a group's session without vehicles[2]'s channel: one line naming it."""
    from quadteleop.commands.common import load_scenario
    from quadteleop.report import session_result
    from sessions.mcap import SessionLog, Stream

    scn = load_scenario(GROUP)
    t = np.arange(5, dtype=float)
    three = np.zeros((5, 3))

    def stream() -> Stream:
        return Stream(np.arange(5), t, t, {"p": three, "v": three, "vp": three,
                                          "mass_kg": np.full(5, 0.8)})  # fmt: skip

    log = SessionLog(Path("g.mcap"), {}, scn)
    log.streams = {"slave/state": stream(), VEHICLE_STATE_KEYS[0]: stream()}
    with pytest.raises(ValueError, match=r"^g\.mcap: no states recorded of vehicles\[2\]"):
        session_result(log)
    log.streams |= {VEHICLE_STATE_KEYS[1]: stream(), VEHICLE_STATE_KEYS[2]: stream()}
    res = session_result(log)
    assert res.series["fleet_x"].shape == (5, 4, 3)


@pytest.mark.browser
@pytest.mark.realtime
def test_the_web_ui_flies_a_group_and_reads_out_its_closest_pair(tmp_path):
    """group-task through the whole stack and Debian's chromium: the readout names the group,
    the formation's centre and the closest pair; keys fly the group, every vehicle lifts off
    (its own key's state), and the closest pair read out is the vehicles' own."""
    from playwright.sync_api import sync_playwright

    from tests.browser import launch_browser, wait_rendered
    from tests.test_webui import Stack as UiStack
    from tests.test_webui import patience_ms, release_focus, wait_page_text

    stack = UiStack(tmp_path)
    for name in ("slave", "master", "webui"):
        args = stack.commands[name]
        if "--scenario" in args:
            args[args.index("--scenario") + 1] = GROUP
        else:
            args += ["--scenario", GROUP]
    cfg_keys = None
    try:
        stack.start()
        from channel.transport import TransportConfig

        cfg = TransportConfig(connect=(f"tcp/127.0.0.1:{stack.zport}",), prefix=stack.prefix)
        cfg_keys = cfg.keys
        with open_session(cfg) as session, sync_playwright() as pw:
            slots = [subscribe_latest(session, cfg_keys.slave_state, decode_vehicle_state)] + [
                subscribe_latest(session, cfg_keys.vehicle_state(i), decode_vehicle_state)
                for i in range(1, 4)
            ]
            for slot in slots:
                assert slot.wait(30.0), stack.logs()
            import tempfile

            with tempfile.TemporaryDirectory() as profile:
                ctx = launch_browser(pw, profile)
                try:
                    page = ctx.new_page()
                    page.goto(stack.url)
                    page.wait_for_selector("canvas[data-engine]", timeout=patience_ms())
                    wait_rendered(page)
                    assert wait_page_text(page, "group 4 vehicles", 30.0), stack.logs()
                    assert wait_page_text(page, "closest pair 0.80 m now", 30.0)
                    text = page.evaluate("() => document.body.innerText")
                    assert "formation centre N -1.50 m · E -1.50 m" in text, text
                    release_focus(page)
                    for _ in range(4):
                        page.keyboard.press("u")  # up: the group lifts off
                    ok = slots[0].wait_for(
                        lambda m: (
                            all((s.get() or m).body.p_world_m[2] < -0.3 for s in slots[1:])
                            and m.body.p_world_m[2] < -0.3
                        ),
                        timeout_s=60.0,
                    )
                    assert ok, [s.get() for s in slots]
                    page.keyboard.press("h")
                    # the readout's closest pair is the vehicles' own, within what 60 Hz moves
                    states = [s.get().body.p_world_m for s in slots]  # type: ignore[union-attr]
                    least = min(
                        math.dist(a, b) for i, a in enumerate(states) for b in states[i + 1 :]
                    )
                    assert least > 0.15

                    def read_out() -> float | None:
                        text = page.evaluate("() => document.body.innerText")
                        m = re.search(r"closest pair ([0-9.]+) m now", text)
                        return float(m.group(1)) if m else None

                    # the readout's is the vehicles' own (2 Hz against their 60 Hz states)
                    deadline = time.monotonic() + 10.0
                    shown = read_out()
                    while (shown is None or abs(shown - least) > 0.1) and (
                        time.monotonic() < deadline
                    ):
                        time.sleep(0.5)
                        states = [s.get().body.p_world_m for s in slots]  # type: ignore[union-attr]
                        least = min(
                            math.dist(a, b) for i, a in enumerate(states) for b in states[i + 1 :]
                        )
                        shown = read_out()
                    assert shown is not None and abs(shown - least) <= 0.1, (shown, least)
                finally:
                    ctx.close()
    finally:
        codes = stack.stop()
    assert codes["webui"] == 0, stack.logs()
