"""Visual meshes for the browser demo: the LR Mate 200iD/7L arm, the handed-over drill, the
pedestal and the human capsules. All the geometry is this project's own, built from trimesh
primitives (cylinders, boxes, convex hulls of them); no vendor meshes are used. The arm is
proportioned from the URDF: every joint position and axis is read from the pinocchio model, so
the housings sit on the joint axes and the links span the joint offsets; the sizes (radii,
widths, in metres) are chosen to look like an LR Mate and to stay inside the collision capsules
of assets/lrmate200id7l.toml."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
import trimesh

if TYPE_CHECKING:
    from .robot import RobotModel

GREY = (71, 71, 71)            # base (FANUC descriptions: about 0.28)
YELLOW = (245, 194, 33)        # links 1-5, FANUC yellow (0.96, 0.76, 0.13)
DARK_GREY = (38, 38, 38)       # link 6 / flange (0.15)
DRILL_TEAL = (0, 120, 110)     # the handed-over tool

LINK_NAMES = ["base_link", "link_1", "link_2", "link_3", "link_4", "link_5", "link_6"]


@dataclass(frozen=True)
class LinkVisual:
    """One coloured mesh rigidly attached to a URDF link.

    frame: URDF link name the vertices are expressed in; mesh: vertices in metres in that frame;
    color: RGB 0..255.
    """

    frame: str
    mesh: trimesh.Trimesh
    color: tuple[int, int, int]


# ---- primitives ---------------------------------------------------------------------------------
def _cyl(radius: float, p0, p1, sections: int = 24) -> trimesh.Trimesh:
    """Solid cylinder of `radius` (m) whose axis runs from p0 to p1 (m)."""
    return trimesh.creation.cylinder(radius=radius, segment=np.array([p0, p1], dtype=float),
                                     sections=sections)


def _axial(radius: float, centre, axis, lo: float, hi: float, sections: int = 24) -> trimesh.Trimesh:
    """Cylinder along unit `axis` through `centre`, spanning lo..hi (m) along the axis."""
    centre, axis = np.asarray(centre, float), np.asarray(axis, float)
    return _cyl(radius, centre + lo * axis, centre + hi * axis, sections)


def _box(lo, hi) -> trimesh.Trimesh:
    """Axis-aligned box between corners lo and hi (m)."""
    return trimesh.creation.box(bounds=np.array([lo, hi], dtype=float))


def _hull(*parts: trimesh.Trimesh) -> trimesh.Trimesh:
    """Convex hull of the parts' vertices (a smooth, watertight blend of them)."""
    return trimesh.convex.convex_hull(np.vstack([p.vertices for p in parts]))


def _union(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Boolean-free union: the parts concatenated into one mesh (they may interpenetrate)."""
    mesh = trimesh.util.concatenate(parts)
    return mesh


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


# ---- joint layout from the URDF -----------------------------------------------------------------
@dataclass(frozen=True)
class _LinkLayout:
    """A link's own joint and its child joint, in the link frame: origins (m) and unit axes."""

    origin: np.ndarray        # the link's own joint origin
    axis: np.ndarray | None   # the link's own joint axis (None for base_link)
    child: np.ndarray | None  # the child joint origin
    child_axis: np.ndarray | None


def _joint_axes(model: pin.Model) -> dict[int, np.ndarray]:
    """Unit rotation axis of every revolute joint in its own joint frame (from its Jacobian)."""
    data = model.createData()
    q0 = pin.neutral(model)
    pin.computeJointJacobians(model, data, q0)
    axes = {}
    for j in range(1, model.njoints):
        J = pin.getJointJacobian(model, data, j, pin.LOCAL)
        axes[j] = _unit(J[3:, model.idx_vs[j]])
    return axes


def _layout(model: pin.Model) -> dict[str, _LinkLayout]:
    """Joint origins and axes of each arm link, expressed in that link's frame."""
    axes = _joint_axes(model)
    out = {}
    for name in LINK_NAMES:
        frame = model.frames[model.getFrameId(name)]
        F_inv = frame.placement.inverse()            # joint frame -> link frame
        j = frame.parentJoint
        own_axis = F_inv.rotation @ axes[j] if j > 0 else None
        children = [k for k in range(1, model.njoints) if model.parents[k] == j]
        child = child_axis = None
        if children:
            k = children[0]
            M = F_inv * model.jointPlacements[k]
            child = M.translation.copy()
            child_axis = M.rotation @ axes[k]
        out[name] = _LinkLayout(origin=F_inv.translation.copy(), axis=own_axis, child=child,
                                child_axis=child_axis)
    return out


# ---- the arm ------------------------------------------------------------------------------------
def robot_visuals(robot: RobotModel) -> list[LinkVisual]:
    """Visual meshes of the arm, one LinkVisual per link (base_link .. link_6), in FANUC colours.

    Vertices are in each link's frame (m). Joint positions and axes come from robot.model, so the
    meshes follow the URDF; the cross-section sizes are fixed, LR Mate-like values.
    """
    L = _layout(robot.model)

    # base_link: squat round base, grey. Up = J1 axis; J1 origin at j1.
    b = L["base_link"]
    sign = 1.0 if float(b.child @ b.child_axis) >= 0.0 else -1.0
    up = sign * b.child_axis                       # J1 axis, pointing from the base to J1
    h1 = float(b.child @ up)                       # J1 height above the base bottom (0.33)
    foot = b.child - h1 * up                       # base bottom on the J1 axis
    base_top = 0.48 * h1                           # top of the fixed base (0.158)
    base = _union([
        _axial(0.115, foot, up, 0.0, 0.018, 32),                  # foot flange
        _axial(0.100, foot, up, 0.018, base_top - 0.008, 32),     # round body
        _axial(0.092, foot, up, base_top - 0.008, base_top, 32),  # chamfer ring
    ])

    # link_1: J1 turret with a saddle up to J2 and the J2 motor on the +side.
    t = L["link_1"]
    z1, j2, a2 = sign * t.axis, t.child, t.child_axis
    below = h1 - base_top                          # link_1 origin above the fixed base top
    turret_disc = _axial(0.098, t.origin, z1, -below, -below + 0.07, 32)
    saddle = _hull(
        _axial(0.088, t.origin, z1, -below + 0.06, -below + 0.08, 32),
        _axial(0.068, j2, a2, 0.040, 0.085, 24),
    )
    j2_motor = _axial(0.048, j2, a2, 0.085, 0.125, 24)
    j2_cap = _axial(0.055, j2, a2, -0.070, -0.040, 24)        # bearing cover on the other side
    cap_strut = _hull(                                        # holds the bearing cover
        _axial(0.088, t.origin, z1, -below + 0.06, -below + 0.08, 32),
        _axial(0.045, j2, a2, -0.070, -0.040, 16),
    )
    turret = _union([turret_disc, saddle, j2_motor, j2_cap, cap_strut])

    # link_2: slim, tapered upper arm from J2 to J3 (vertical at q = 0).
    u = L["link_2"]
    upper = _union([
        _hull(_axial(0.058, u.origin, u.axis, -0.040, 0.040, 24),
              _axial(0.048, u.child, u.child_axis, -0.036, 0.036, 24)),
        _axial(0.062, u.origin, u.axis, -0.040, 0.040, 24),   # J2 hub
    ])

    # link_3: J3 housing (around the J3 axis) blended into the J4 housing (around the forearm
    # axis), with the J3 motor on the side.
    e = L["link_3"]
    f = L["link_4"]
    toward_j5 = f.child - f.origin                  # forearm direction, in the link_4 frame
    a4 = e.child_axis if float(f.axis @ toward_j5) > 0 else -e.child_axis   # J4 axis, forward
    j3_housing = _axial(0.062, e.origin, e.axis, -0.072, 0.072, 24)
    j4_housing = _axial(0.055, e.child, a4, -0.090, 0.030, 24)
    elbow = _union([
        _hull(j3_housing, j4_housing),
        _axial(0.040, e.origin, e.axis, 0.072, 0.100, 16),    # J3 motor
    ])

    # link_4: round forearm from J4 along the J4 axis, ending in a fork around the J5 axis.
    j5, a5 = f.child, f.child_axis
    length = float(np.linalg.norm(j5 - f.origin))
    fwd = _unit(j5 - f.origin)
    x_bridge = length - 0.08                        # fork bridge centre (0.34)
    bridge_c = f.origin + x_bridge * fwd
    parts = [
        _axial(0.042, f.origin, fwd, 0.0, x_bridge, 24),      # tube
        _axial(0.038, bridge_c, a5, -0.054, 0.054, 24),       # fork bridge
    ]
    for s in (-1.0, 1.0):
        lo, hi = sorted((s * 0.040, s * 0.054))
        parts.append(_hull(_axial(0.036, j5, a5, lo, hi, 24),
                           _axial(0.036, bridge_c, a5, lo, hi, 24)))   # prong
    forearm = _union(parts)

    # link_5: wrist body between the prongs, from J5 to the J6 flange.
    w = L["link_5"]
    j6, a6 = w.child, w.child_axis
    reach = float(np.linalg.norm(j6 - w.origin))
    fwd5 = _unit(j6 - w.origin)
    wrist = _union([
        _axial(0.034, w.origin, w.axis, -0.038, 0.038, 24),   # J5 hub
        _axial(0.033, w.origin, fwd5, 0.0, reach - 0.012, 24),
    ])

    # link_6: the small flange disk at J6 (the flange face is the link_6 origin).
    g = L["link_6"]
    out6 = g.axis if float(a6 @ fwd5) > 0 else -g.axis        # J6 axis pointing out of the wrist
    flange = _union([
        _axial(0.031, g.origin, out6, -0.012, 0.0, 24),
        _axial(0.0125, g.origin, out6, 0.0, 0.004, 16),       # pilot boss
    ])

    return [
        LinkVisual("base_link", base, GREY),
        LinkVisual("link_1", turret, YELLOW),
        LinkVisual("link_2", upper, YELLOW),
        LinkVisual("link_3", elbow, YELLOW),
        LinkVisual("link_4", forearm, YELLOW),
        LinkVisual("link_5", wrist, YELLOW),
        LinkVisual("link_6", flange, DARK_GREY),
    ]


# ---- the tool -----------------------------------------------------------------------------------
def tool_visual() -> LinkVisual:
    """The handed-over power drill in the flange frame: body along +x from the flange face to a
    chuck and bit ending at x = 0.2 m (the tool_tip frame), pistol grip and battery toward +z."""
    x = np.array([1.0, 0.0, 0.0])
    o = np.zeros(3)
    parts = [
        _axial(0.031, o, x, 0.000, 0.012, 24),     # adapter plate on the flange
        _axial(0.028, o, x, 0.012, 0.125, 24),     # motor body
        _axial(0.022, o, x, 0.125, 0.140, 24),     # gearbox nose
        _axial(0.014, o, x, 0.140, 0.170, 16),     # chuck
        _axial(0.004, o, x, 0.170, 0.200, 8),      # bit
        _hull(_box([0.048, -0.015, 0.015], [0.088, 0.015, 0.030]),     # pistol grip
              _box([0.030, -0.016, 0.100], [0.068, 0.016, 0.110])),
        _box([0.088, -0.006, 0.028], [0.098, 0.006, 0.046]),           # trigger
        _box([0.015, -0.030, 0.108], [0.100, 0.030, 0.140]),           # battery pack
    ]
    return LinkVisual("flange", _union(parts), DRILL_TEAL)


# ---- the scene ----------------------------------------------------------------------------------
def pedestal_mesh(height: float = 0.87) -> trimesh.Trimesh:
    """The pedestal in the world frame (z up, floor at z = 0): a 0.40 m square foot plate, a
    0.22 m square column and a 0.32 m square top plate whose top face is at z = height (m)."""
    foot, top = 0.02, 0.025
    return _union([
        _box([-0.20, -0.20, 0.0], [0.20, 0.20, foot]),
        _box([-0.11, -0.11, foot], [0.11, 0.11, height - top]),
        _box([-0.16, -0.16, height - top], [0.16, 0.16, height]),
    ])


def human_capsule_mesh(radius: float, length: float, sections: int = 16) -> trimesh.Trimesh:
    """A capsule centred at the origin along +z: cap centres at z = +-length/2, `radius` (m).

    length = 0 gives a sphere of that radius.
    """
    if radius <= 0.0:
        raise ValueError(f"capsule radius must be positive, got {radius}")
    # trimesh's capsule is two hemispheres joined by a cylinder of `height`; at height 0 the
    # hemispheres close into a sphere. Negative lengths are treated as 0.
    return trimesh.creation.capsule(height=max(float(length), 0.0), radius=radius,
                                    count=[sections, sections])
