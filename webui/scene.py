"""The 3D scene: world, vehicle, virtual point, trail, and the master's console.

Drawn in NED directly (viser's up is -z), with the stylus workspace enlarged beside the arena.
Design: docs/design.md, "Web UI", "The scene".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import viser

from channel.wire import VehicleState
from core.vec import Vec3
from master.operator import GOTO, LAND, GoalSpec
from webui.world import Obstacle, World

COLUMN_HEIGHT_M = 2.2  # columns are infinite; drawn this tall
ARM_M = 0.2  # vehicle centre to rotor axis, m
ROTOR_RADIUS_M = 0.08
FORCE_SCALE_M_PER_N = 0.12  # felt-force arrow length per newton, scene metres
FORCE_MIN_M = 0.3  # a felt force above FORCE_SHOWN_N is drawn at least this long, m
FORCE_MAX_M = 1.5  # and at most this long, m
FORCE_SHOWN_N = 0.05  # below this the arrow is hidden (zero length), N
# The arrow's colour by magnitude (N): cyan, amber, magenta; none of them the gizmo's red,
# green or blue.
FORCE_COLOURS = ((0.0, (0, 200, 255)), (3.0, (255, 190, 0)), (8.0, (255, 0, 200)))


def force_arrow(force_N: Sequence[float]) -> tuple[npt.NDArray[np.float64], tuple[int, int, int]]:
    """The felt-force arrow's vector (scene metres: FORCE_SCALE_M_PER_N, at least FORCE_MIN_M
    and at most FORCE_MAX_M long, zero below FORCE_SHOWN_N) and its colour, interpolated in
    FORCE_COLOURS by the magnitude."""
    f = np.array(force_N, dtype=np.float64)
    mag = float(np.linalg.norm(f)) if np.all(np.isfinite(f)) else 0.0
    if mag < FORCE_SHOWN_N:
        return np.zeros(3), FORCE_COLOURS[0][1]
    length = min(max(mag * FORCE_SCALE_M_PER_N, FORCE_MIN_M), FORCE_MAX_M)
    colour = FORCE_COLOURS[-1][1]
    for (n0, c0), (n1, c1) in zip(FORCE_COLOURS, FORCE_COLOURS[1:], strict=False):
        if mag <= n1:
            a = (mag - n0) / (n1 - n0)
            colour = tuple(round(c0[i] + a * (c1[i] - c0[i])) for i in range(3))  # type: ignore[assignment]
            break
    return f * (length / mag), colour


CONSOLE_RADIUS_M = 0.6  # drawn radius of the stylus workspace, scene metres
HANDLE_SIZE_M = 0.3  # size of the drag gizmo, scene metres

GREY = (150, 150, 160)
INFLUENCE = (255, 160, 60)
PAD = (60, 170, 90)
START = (40, 110, 230)
BODY = (45, 45, 55)
ARM = (80, 80, 92)
FRONT = (220, 60, 50)
REAR = (70, 70, 82)
VP = (255, 140, 0)
TRAIL = (40, 120, 220)
STYLUS = (30, 60, 160)
SPRING = (120, 120, 120)
FORCE = (230, 30, 30)
TOLERANCE = (20, 80, 35)  # a goal's tolerance ring
CENTRE = (120, 40, 200)  # a group's formation centre
RING_SEGMENTS = 64


def ring(centre_m: Vec3, radius_m: float, n: int = RING_SEGMENTS) -> npt.NDArray[np.float32]:
    """A horizontal circle (NED: in a plane of constant down) as (n, 2, 3) line segments."""
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    pts = np.stack(
        [centre_m[0] + radius_m * np.cos(a), centre_m[1] + radius_m * np.sin(a),
         np.full_like(a, centre_m[2])], axis=1
    )  # fmt: skip
    return segments(pts)


@dataclass(frozen=True, slots=True)
class ConsoleLayout:
    """Where the master's console is drawn, and the camera that shows it with the arena."""

    centre_m: Vec3  # console centre in the scene (NED), m
    scale: float  # scene metres per stylus metre
    camera_m: Vec3  # initial camera position (NED), m
    look_at_m: Vec3  # initial camera target (NED), m


def arena_bounds(world: World) -> tuple[float, float, float, float]:
    """(north min, north max, east min, east max) of everything drawn on the ground."""
    ns, es = [world.start_m[0]], [world.start_m[1]]
    ns += [s[0] for s in world.starts_m]  # a group's every start
    es += [s[1] for s in world.starts_m]
    for o in world.obstacles:
        ns += [o.centre_m[0] - o.influence_m, o.centre_m[0] + o.influence_m]
        es += [o.centre_m[1] - o.influence_m, o.centre_m[1] + o.influence_m]
    for p in world.pads:
        ns += [p.centre_m[0] - p.radius_m, p.centre_m[0] + p.radius_m]
        es += [p.centre_m[1] - p.radius_m, p.centre_m[1] + p.radius_m]
    return min(ns), max(ns), min(es), max(es)


def console_layout(world: World) -> ConsoleLayout:
    """The console west of the start (left, seen from behind the start looking north)."""
    n0, n1, e0, e1 = arena_bounds(world)
    ec = 0.5 * (e0 + e1)
    # Seen from behind the start, a little west and above; the look-at point sits east of
    # the arena's middle so that the arena stays clear of the control panel on the right.
    return ConsoleLayout(
        centre_m=(n0 + 0.5, e0 - 0.7, -1.0),
        scale=CONSOLE_RADIUS_M / world.workspace_radius_m,
        camera_m=(n0 - 1.6, ec - 1.6, -3.3),
        look_at_m=(n0 + 1.4, ec + 0.2, -0.2),
    )


@dataclass(frozen=True, slots=True)
class CameraView:
    """A camera preset: where the camera is and what it looks at (NED, scene metres)."""

    position_m: Vec3
    look_at_m: Vec3


CAMERAS = ("overview", "follow", "top-down")  # the panel's presets
FOLLOW_OFFSET_M: Vec3 = (-2.2, -1.2, -1.6)  # follow: behind (south-west of) and above, m
WIDE_ASPECT = 1.6  # the presets are framed for a screen this wide (width / height)
MAX_BACK_OFF = 2.0  # farthest a narrow screen's camera backs off, times the preset's distance
PORTRAIT_LIFT = 0.25  # upright, the look-at point shows this far above the centre (of H)
FOV_Y_RAD = math.radians(75.0)  # viser's vertical field of view


def camera_view(
    world: World, preset: str, vehicle_m: Vec3 | None = None, aspect: float = WIDE_ASPECT
) -> CameraView:
    """The camera of a preset: "overview" sees every pad, the obstacles and the start from
    south-west and above; "top-down" looks straight down on the arena (north up on the
    screen); "follow" sits behind and above the vehicle, looking at it. On a screen narrower
    than WIDE_ASPECT (width / height: a phone held upright) the camera backs off along its
    line of sight, so that what a wide screen shows side by side stays in view."""
    n0, n1, e0, e1 = arena_bounds(world)
    cn, ce = 0.5 * (n0 + n1), 0.5 * (e0 + e1)
    span = max(n1 - n0, e1 - e0, 2.0)
    if preset == "follow" and vehicle_m is not None:
        x = vehicle_m
        o = FOLLOW_OFFSET_M
        view = CameraView((x[0] + o[0], x[1] + o[1], x[2] + o[2]), x)
    elif preset == "top-down":
        # a hair south of straight above, so that "up" on the screen is north
        view = CameraView((cn - 0.01 * span, ce, -1.6 * span - 1.0), (cn, ce, 0.0))
    else:
        view = CameraView((n0 - 0.9 * span, ce - 0.6 * span, -1.1 * span), (cn, ce, -0.3))
    return backed_off(view, aspect)


def backed_off(view: CameraView, aspect: float) -> CameraView:
    """`view` for a screen of `aspect` (width / height) narrower than WIDE_ASPECT: from
    farther along its line of sight (sqrt(WIDE_ASPECT / aspect) times, at most MAX_BACK_OFF:
    the width seen grows with the distance, the vehicle should not shrink to a dot) and, held
    upright (aspect < 1: viser's bottom sheet covers up to 60 % of the screen from below),
    moved down along the screen's up so that the look-at point shows PORTRAIT_LIFT of the
    height above the centre, in the part of the screen the sheet leaves free. Unchanged for
    a wide screen or a bad aspect."""
    if not (math.isfinite(aspect) and 0.0 < aspect < WIDE_ASPECT):
        return view
    k = min(MAX_BACK_OFF, math.sqrt(WIDE_ASPECT / aspect))
    p, a = np.array(view.position_m), np.array(view.look_at_m)
    p = a + k * (p - a)
    if aspect < 1.0:
        d = float(np.linalg.norm(a - p))
        f = (a - p) / d
        r = np.cross(f, (0.0, 0.0, -1.0))  # NED: up is -z
        if np.linalg.norm(r) > 1e-9:  # (looking straight down: no lift)
            r /= np.linalg.norm(r)
            u = np.cross(r, f)
            shift = -PORTRAIT_LIFT * 2.0 * d * math.tan(0.5 * FOV_Y_RAD) * u
            p, a = p + shift, a + shift
    return CameraView(
        (float(p[0]), float(p[1]), float(p[2])), (float(a[0]), float(a[1]), float(a[2]))
    )


class _Body:
    """One vehicle's nodes under `path`: the airframe, and beside it its VP, the tracking
    error line and the drop line (altitude cue: the vehicle above its ground point)."""

    def __init__(self, sc: viser.SceneApi, path: str, start: Vec3, k: int, n: int) -> None:
        self.frame = sc.add_frame(path, show_axes=False, position=start)
        for i, yaw in enumerate((math.pi / 4.0, -math.pi / 4.0)):
            sc.add_box(
                f"{path}/arm{i}",
                color=ARM,
                dimensions=(2.0 * ARM_M, 0.022, 0.016),
                wxyz=_yaw_wxyz(yaw),
            )
        sc.add_box(f"{path}/body", color=BODY, dimensions=(0.09, 0.07, 0.04))
        c = ARM_M / math.sqrt(2.0)
        for i, (north, east) in enumerate(((c, c), (c, -c), (-c, c), (-c, -c))):
            sc.add_cylinder(
                f"{path}/rotor{i}",
                radius=ROTOR_RADIUS_M,
                height=0.008,
                color=FRONT if north > 0 else REAR,
                opacity=0.75,
                position=(north, east, -0.02),
            )
        sc.add_arrows(
            f"{path}/heading",
            np.array([[[0.0, 0.0, -0.03], [0.2, 0.0, -0.03]]], dtype=np.float32),
            FRONT,
            shaft_radius=0.008,
            head_radius=0.02,
            head_length=0.04,
        )
        if n > 1:
            sc.add_label(f"{path}/label", f"vehicle {k + 1}", position=(0.0, 0.0, -0.12))
        # vehicles[0]'s nodes named as one vehicle's always were; the others' are siblings,
        # not children (a child's position is relative to its parent's in viser)
        vp, error, drop = (
            ("/vp", "/tracking_error", "/vehicle_drop")
            if k == 0
            else (f"/vps/{k}", f"/tracking_errors/{k}", f"/vehicle_drops/{k}")
        )
        self.vp = sc.add_icosphere(
            vp, radius=0.035, color=VP, opacity=0.85, position=start, cast_shadow=False
        )
        s = start
        self.error_line = sc.add_line_segments(
            error, segments(np.array([s, s])), VP, thickness=0.008
        )
        self.drop = sc.add_line_segments(
            drop,
            segments(np.array([s, (s[0], s[1], 0.0)])),
            BODY,
            thickness=0.004,
        )

    def show(self, s: VehicleState) -> None:
        self.frame.position = s.p_world_m
        self.frame.wxyz = s.q_world_body_wxyz
        self.vp.position = s.vp_world_m
        self.error_line.points = segments(np.array([s.p_world_m, s.vp_world_m]))
        x, y, _ = s.p_world_m
        self.drop.points = segments(np.array([s.p_world_m, (x, y, 0.0)]))


def _yaw_wxyz(yaw_rad: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw_rad / 2.0), 0.0, 0.0, math.sin(yaw_rad / 2.0))


def segments(points: npt.NDArray[np.float64]) -> npt.NDArray[np.float32]:
    """(N, 3) polyline points -> (N - 1, 2, 3) line segments (one degenerate if N < 2)."""
    if len(points) < 2:
        p = points[0] if len(points) else np.zeros(3)
        return np.stack([p, p])[None].astype(np.float32)
    return np.stack([points[:-1], points[1:]], axis=1).astype(np.float32)


class Scene:
    """Builds the scene once; the UI loop moves its dynamic nodes."""

    def __init__(self, server: viser.ViserServer, world: World, layout: ConsoleLayout) -> None:
        self.layout = layout
        sc = self._sc = server.scene
        sc.set_up_direction("-z")
        n0, n1, e0, e1 = arena_bounds(world)
        size = 2.0 * math.ceil(max(n1 - n0, e1 - e0, 4.0) / 2.0 + 1.0)
        sc.add_grid(
            "/ground",
            width=size,
            height=size,
            plane="xy",
            position=(0.5 * (n0 + n1), 0.5 * (e0 + e1), 0.0),
            cell_size=0.25,
            section_size=1.0,
            plane_color=(235, 238, 240),
            plane_opacity=0.6,
        )
        for i, o in enumerate(world.obstacles):
            self._obstacle(sc, i, o)
        for i, p in enumerate(world.pads):
            sc.add_cylinder(
                f"/pads/{i}",
                radius=p.radius_m,
                height=0.01,
                color=PAD,
                position=(p.centre_m[0], p.centre_m[1], -0.005),
                cast_shadow=False,
            )
            sc.add_label(f"/pads/{i}/label", p.name, position=(0.0, 0.0, -0.05))
        s = world.start_m
        sc.add_icosphere("/start", radius=0.03, color=START, position=s, cast_shadow=False)
        sc.add_line_segments(
            "/start/drop",
            np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, -s[2]]]], dtype=np.float32),
            START,
            thickness=0.006,
        )
        sc.add_label("/start/label", "start", position=(0.0, 0.0, -0.08))
        # compass marks at the ground grid's north and east edges (NED: x north, y east)
        half = 0.5 * size
        sc.add_label("/compass/N", "N", position=(0.5 * (n0 + n1) + half, 0.5 * (e0 + e1), 0.0))
        sc.add_label("/compass/E", "E", position=(0.5 * (n0 + n1), 0.5 * (e0 + e1) + half, 0.0))
        # The vehicle (a group: vehicles[0]) at /vehicle, a group's others at /vehicles/<k>;
        # each with its VP, tracking error line and drop line; a group's labelled 1 to N
        starts = world.starts_m or (s,)
        self.bodies = [
            _Body(sc, "/vehicle" if k == 0 else f"/vehicles/{k}", start, k, len(starts))
            for k, start in enumerate(starts)
        ]
        self.vehicle = self.bodies[0].frame
        self.centre = (
            sc.add_icosphere(
                "/formation_centre", radius=0.03, color=CENTRE, position=s, cast_shadow=False
            )
            if len(starts) > 1
            else None
        )
        if self.centre is not None:
            sc.add_label("/formation_centre/label", "centre", position=(0.0, 0.0, -0.07))
        self.trail = sc.add_line_segments("/trail", segments(np.array([s])), TRAIL, thickness=0.012)
        self.failsafe_label = sc.add_label(
            "/vehicle/failsafe", "", position=(0.0, 0.0, -0.25), visible=False
        )
        self._console(sc, world, layout)

    @staticmethod
    def _obstacle(sc: viser.SceneApi, i: int, o: Obstacle) -> None:
        if o.kind == "column":
            pos = (o.centre_m[0], o.centre_m[1], -COLUMN_HEIGHT_M / 2.0)
            sc.add_cylinder(
                f"/obstacles/{i}",
                radius=o.radius_m,
                height=COLUMN_HEIGHT_M,
                color=GREY,
                position=pos,
            )
            sc.add_cylinder(
                f"/obstacles/{i}_influence",
                radius=o.influence_m,
                height=COLUMN_HEIGHT_M,
                color=INFLUENCE,
                opacity=0.12,
                position=pos,
                cast_shadow=False,
                receive_shadow=False,
            )
        else:
            sc.add_icosphere(f"/obstacles/{i}", radius=o.radius_m, color=GREY, position=o.centre_m)
            sc.add_icosphere(
                f"/obstacles/{i}_influence",
                radius=o.influence_m,
                color=INFLUENCE,
                opacity=0.12,
                position=o.centre_m,
                cast_shadow=False,
                receive_shadow=False,
            )

    def _console(self, sc: viser.SceneApi, world: World, layout: ConsoleLayout) -> None:
        r = world.workspace_radius_m * layout.scale
        sc.add_frame("/console", show_axes=False, position=layout.centre_m)
        sc.add_icosphere("/console/centre", radius=0.012, color=SPRING, cast_shadow=False)
        sc.add_icosphere(
            "/console/workspace",
            radius=r,
            color=(150, 170, 200),
            opacity=0.1,
            cast_shadow=False,
            receive_shadow=False,
        )
        sc.add_label(
            "/console/label",
            f"master stylus (x{layout.scale:g})",
            position=(0.0, 0.0, -1.25 * r),
        )
        self.stylus = sc.add_icosphere(
            "/console/stylus", radius=0.035, color=STYLUS, cast_shadow=False
        )
        self.spring = sc.add_line_segments(
            "/console/spring", segments(np.zeros((2, 3))), SPRING, thickness=0.006
        )
        self.force = sc.add_arrows(
            "/console/force",
            np.zeros((1, 2, 3), dtype=np.float32),
            FORCE,
            shaft_radius=0.025,
            head_radius=0.06,
            head_length=0.09,
        )
        self._force_colour: tuple[int, int, int] | None = None
        self.handle = sc.add_transform_controls(
            "/console/hand",
            scale=HANDLE_SIZE_M,
            disable_rotations=True,
            depth_test=False,
        )

    def show_goal_tolerances(self, specs: Sequence[GoalSpec]) -> None:
        """Each landing's and each point goal's tolerance, as the task monitor scores it: a
        ring on the ground of the radius the vehicle's centre must land within (a vehicle
        0.28 m off a pad's centre overlaps the pad with its arms and did not count), and one
        around a point to reach."""
        seen: set[tuple[int, Vec3, float]] = set()
        for i, g in enumerate(specs):
            if g.kind == LAND:
                key = (LAND, (g.point[0], g.point[1], -0.015), g.radius_m)
                text = f"centre within {g.radius_m:.2f} m"
            elif g.kind == GOTO:
                key = (GOTO, g.point, g.tolerance_m)
                text = f"within {g.tolerance_m:.2f} m"
            else:
                continue
            if key in seen:
                continue
            seen.add(key)
            _, centre, radius = key
            self._sc.add_line_segments(
                f"/goals/{i}", ring(centre, radius), TOLERANCE, thickness=0.012
            )
            self._sc.add_label(
                f"/goals/{i}/label", text, position=(centre[0] - radius, centre[1], centre[2])
            )

    def show_vehicle(self, s: VehicleState, k: int = 0) -> None:
        """Pose of vehicle k (one vehicle: 0), its VP, the tracking error between them, the
        drop line."""
        self.bodies[k].show(s)

    def show_centre(self, p: Vec3) -> None:
        """A group's formation centre (the vehicles' mean position; one vehicle: none)."""
        if self.centre is not None:
            self.centre.position = p

    def show_failsafe(self, code: int, name: str) -> None:
        """A label over the vehicle while the slave is in a failsafe state."""
        self.failsafe_label.visible = code != 0
        if code:
            self.failsafe_label.text = f"failsafe: {name}"

    def show_trail(self, points: npt.NDArray[np.float64]) -> None:
        """The vehicle's recent path, (N, 3)."""
        self.trail.points = segments(points)

    def show_master(self, q_m: Sequence[float], force_N: Sequence[float]) -> None:
        """The stylus q and the felt force, in the console (stylus metres, newtons)."""
        s = self.layout.scale
        q = np.array(q_m, dtype=np.float64) * s
        f, colour = force_arrow(force_N)
        self.stylus.position = tuple(q)
        self.force.points = np.array([[q, q + f]], dtype=np.float32)
        if colour != self._force_colour:
            self._force_colour = colour
            self.force.colors = np.array(colour, dtype=np.uint8)

    def show_spring(self, q_m: Sequence[float], hand_m: Sequence[float]) -> None:
        """The hand's spring, from the stylus q to the hand target h."""
        s = self.layout.scale
        self.spring.points = segments(np.array([q_m, hand_m], dtype=np.float64) * s)
