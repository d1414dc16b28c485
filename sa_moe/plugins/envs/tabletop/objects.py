"""The tabletop's object catalogue: primitives-only stand-ins for LIBERO's objects and fixtures.

Every object is built from boxes and cylinders (no meshes, no textures), so a scene compiles in
milliseconds and renders in well under a millisecond per 128 px frame. Units are metres; the
table top is the plane z = 0 and every object's frame sits at the centre of its footprint on the
surface it rests on (so ``height`` is the offset from that frame to the object's top).

Movable objects are free bodies; fixtures (cabinet with a drawer, stove with a knob, basket) are
fixed to the table, with a slide joint (drawer) and a hinge (knob) as their articulations.
"""

from __future__ import annotations

from dataclasses import dataclass, field

# Colour words -> RGBA, used both for rendering and for the visual (colour) defective instructions.
COLOURS: dict[str, tuple[float, float, float, float]] = {
    "black": (0.07, 0.07, 0.08, 1.0),
    "white": (0.92, 0.92, 0.9, 1.0),
    "red": (0.8, 0.1, 0.1, 1.0),
    "blue": (0.15, 0.3, 0.85, 1.0),
    "green": (0.15, 0.6, 0.2, 1.0),
    "yellow": (0.95, 0.82, 0.15, 1.0),
    "brown": (0.45, 0.28, 0.12, 1.0),
    "orange": (1.0, 0.55, 0.1, 1.0),
    "purple": (0.5, 0.2, 0.65, 1.0),
    "pink": (0.95, 0.55, 0.7, 1.0),
    "grey": (0.45, 0.45, 0.47, 1.0),
}


@dataclass(frozen=True)
class ObjectKind:
    """Geometry and semantics of one kind of object.

    shape: "bowl" | "cylinder" | "box" | "mug" (movable) or "plate" | "cabinet" | "stove" |
    "basket" (fixtures and the plate). half: half-extents (x, y, z) of the bounding box; radius
    for round things. noun: what instructions call it. grasp_depth: how far below the top the
    fingers' centre goes when grasping.
    """

    noun: str
    shape: str
    half: tuple[float, float, float]
    colour: str
    movable: bool = True
    shape_word: str = "round"
    parts: tuple[tuple[str, tuple[float, ...], tuple[float, float, float], str], ...] = field(
        default=()
    )

    @property
    def height(self) -> float:
        """Height of the object's top above its resting surface [m]."""
        return 2.0 * self.half[2]

    @property
    def footprint(self) -> float:
        """Radius of a circle that covers the object's footprint [m] (for layout sampling)."""
        if self.shape in ("bowl", "cylinder", "plate", "mug"):
            return self.half[0] + (0.015 if self.shape == "mug" else 0.0)
        return float((self.half[0] ** 2 + self.half[1] ** 2) ** 0.5)

    @property
    def width(self) -> float:
        """Smallest horizontal extent [m] (what the gripper must span)."""
        return 2.0 * min(self.half[0], self.half[1])


def _can(
    noun: str, r: float, hh: float, colour: str, shape_word: str = "cylindrical"
) -> ObjectKind:
    return ObjectKind(noun, "cylinder", (r, r, hh), colour, shape_word=shape_word)


def _box(noun: str, hx: float, hy: float, hz: float, colour: str) -> ObjectKind:
    return ObjectKind(noun, "box", (hx, hy, hz), colour, shape_word="rectangular")


# Movable objects and the plate. Keys are the catalogue names used in goals (``black_bowl``...).
CATALOGUE: dict[str, ObjectKind] = {
    "black_bowl": ObjectKind("black bowl", "bowl", (0.045, 0.045, 0.02), "black"),
    "white_bowl": ObjectKind("white bowl", "bowl", (0.045, 0.045, 0.02), "white"),
    "plate": ObjectKind("plate", "plate", (0.06, 0.06, 0.006), "white", movable=False),
    "ramekin": _can("ramekin", 0.034, 0.017, "brown", shape_word="round"),
    "cookie_box": _box("cookie box", 0.065, 0.045, 0.014, "orange"),
    "red_cube": ObjectKind("red cube", "box", (0.02, 0.02, 0.02), "red", shape_word="cubic"),
    "blue_cube": ObjectKind("blue cube", "box", (0.02, 0.02, 0.02), "blue", shape_word="cubic"),
    "yellow_mug": ObjectKind("yellow mug", "mug", (0.03, 0.03, 0.035), "yellow"),
    "alphabet_soup": _can("alphabet soup", 0.026, 0.035, "red"),
    "tomato_sauce": _can("tomato sauce", 0.024, 0.03, "orange"),
    "ketchup": _can("ketchup", 0.019, 0.055, "red"),
    "salad_dressing": _can("salad dressing", 0.02, 0.055, "yellow"),
    "bbq_sauce": _can("bbq sauce", 0.02, 0.05, "brown"),
    "wine_bottle": _can("wine bottle", 0.024, 0.07, "green"),
    "cream_cheese": _box("cream cheese", 0.025, 0.018, 0.014, "white"),
    "butter": _box("butter", 0.03, 0.017, 0.013, "yellow"),
    "chocolate_pudding": _box("chocolate pudding", 0.027, 0.02, 0.016, "brown"),
    "milk": _box("milk", 0.022, 0.022, 0.05, "white"),
    "orange_juice": _box("orange juice", 0.022, 0.022, 0.05, "orange"),
}

# Fixtures (fixed to the table). Their half-extents are the footprint used for layout sampling.
FIXTURES: dict[str, ObjectKind] = {
    "cabinet": ObjectKind(
        "wooden cabinet", "cabinet", (0.11, 0.09, 0.055), "brown", movable=False, shape_word="box"
    ),
    "stove": ObjectKind(
        "stove", "stove", (0.09, 0.09, 0.01), "black", movable=False, shape_word="square"
    ),
    "basket": ObjectKind(
        "basket", "basket", (0.09, 0.07, 0.03), "brown", movable=False, shape_word="rectangular"
    ),
}

# Dimensions of the articulated parts (cabinet frame: origin on the table at the footprint
# centre, front face towards -y, i.e. towards the front camera).
DRAWER_TRAVEL = 0.14  # fully open [m]
DRAWER_OPEN = 0.10  # Open(drawer) holds beyond this opening [m]
DRAWER_CLOSED = 0.012  # Close(drawer) holds below this opening [m]
DRAWER_FLOOR = 0.02  # drawer floor top, cabinet frame [m]
DRAWER_WALL_TOP = 0.068
DRAWER_INNER = (0.08, 0.068)  # interior half-extents (x, y)
DRAWER_INNER_CY = -0.005  # interior centre y in the drawer frame
HANDLE_POS = (0.0, -0.105, 0.056)  # in the drawer frame (drawer frame = cabinet frame when shut)
CABINET_TOP = 0.11
KNOB_POS = (0.06, -0.068, 0.02)  # stove frame
KNOB_TOP = 0.075
KNOB_ON = 0.8  # TurnOn holds beyond this angle [rad]
KNOB_OFF = 0.25  # TurnOff holds below this angle [rad]
KNOB_RANGE = 1.6
BURNER_POS = (0.0, 0.015)
BURNER_RADIUS = 0.05
STOVE_TOP = 0.024
BASKET_FLOOR = 0.016
BASKET_INNER = (0.084, 0.064)
BASKET_RIM = 0.06


def _rgba(colour: str | tuple[float, ...]) -> str:
    c = COLOURS[colour] if isinstance(colour, str) else colour
    return " ".join(f"{v:.3g}" for v in c)


def _geom(
    kind: str, size: tuple[float, ...], pos: tuple[float, ...], rgba: str, **attrs: str
) -> str:
    extra = "".join(f' {k}="{v}"' for k, v in attrs.items())
    s = " ".join(f"{v:.4g}" for v in size)
    p = " ".join(f"{v:.4g}" for v in pos)
    return f'<geom type="{kind}" size="{s}" pos="{p}" rgba="{rgba}"{extra}/>'


def movable_body_xml(name: str, kind: ObjectKind) -> str:
    """MJCF of a free body named ``name`` built from ``kind`` (placed later through qpos)."""
    rgba = _rgba(kind.colour)
    hx, hy, hz = kind.half
    g: list[str] = []
    if kind.shape == "bowl":
        # A flat-bottomed bowl: a disc and eight wall slabs (an octagon), open at the top.
        r, wall, bottom = hx, 0.006, 0.008
        g.append(_geom("cylinder", (r - wall, bottom / 2), (0, 0, bottom / 2), rgba, mass="0.05"))
        import math

        seg = 2 * r * math.tan(math.pi / 8) / 2 + 0.001
        for i in range(8):
            a = i * math.pi / 4
            x, y = (r - wall / 2) * math.cos(a), (r - wall / 2) * math.sin(a)
            g.append(
                f'<geom type="box" size="{wall / 2:.4g} {seg:.4g} {hz:.4g}" '
                f'pos="{x:.4g} {y:.4g} {hz:.4g}" euler="0 0 {a:.5f}" rgba="{rgba}" mass="0.02"/>'
            )
    elif kind.shape == "cylinder":
        g.append(_geom("cylinder", (hx, hz), (0, 0, hz), rgba, mass="0.12"))
        # A darker cap so bottles and cans read as such in the images.
        g.append(
            _geom(
                "cylinder",
                (hx * 0.55, 0.004),
                (0, 0, 2 * hz + 0.004),
                _rgba("grey"),
                contype="0",
                conaffinity="0",
                mass="0.001",
            )
        )
    elif kind.shape == "box":
        g.append(_geom("box", (hx, hy, hz), (0, 0, hz), rgba, mass="0.1"))
    elif kind.shape == "mug":
        g.append(_geom("cylinder", (hx, hz), (0, 0, hz), rgba, mass="0.12"))
        g.append(
            _geom(
                "box",
                (0.008, 0.004, hz * 0.6),
                (hx + 0.007, 0, hz),
                rgba,
                contype="0",
                conaffinity="0",
                mass="0.005",
            )
        )
    else:
        raise ValueError(f"object {name!r}: shape {kind.shape!r} is not movable")
    body = "".join(g)
    return (
        f'<body name="{name}" pos="0 0 {hz + 0.5:.4g}"><freejoint name="{name}_free"/>'
        f'<site name="{name}_site" pos="0 0 {hz:.4g}" size="0.003" rgba="0 0 0 0"/>{body}</body>'
    )


def plate_body_xml(name: str, kind: ObjectKind) -> str:
    """MJCF of a plate: a low disc with a raised rim, fixed to the table (moved via body_pos)."""
    rgba = _rgba(kind.colour)
    r, hz = kind.half[0], kind.half[2]
    return (
        f'<body name="{name}" pos="0 0 0">'
        + _geom("cylinder", (r, hz), (0, 0, hz), rgba)
        + _geom(
            "cylinder",
            (r * 0.7, 0.0005),
            (0, 0, 2 * hz),
            _rgba("grey"),
            contype="0",
            conaffinity="0",
        )
        + "</body>"
    )


def cabinet_body_xml(name: str) -> str:
    """MJCF of the wooden cabinet: a shell fixed to the table and a drawer on a slide joint.

    The drawer slides along -y (towards the front camera); its joint ``{name}_drawer_slide``
    reads the opening in metres, 0 = shut, DRAWER_TRAVEL = fully open.
    """
    wood = _rgba("brown")
    dark = "0.3 0.18 0.08 1"
    metal = "0.75 0.75 0.78 1"
    hx, hy = 0.11, 0.09
    shell = [
        _geom("box", (hx, hy, 0.01), (0, 0, CABINET_TOP - 0.01), wood),
        _geom("box", (0.01, hy, 0.05), (-hx + 0.01, 0, 0.05), wood),
        _geom("box", (0.01, hy, 0.05), (hx - 0.01, 0, 0.05), wood),
        _geom("box", (hx, 0.01, 0.05), (0, hy - 0.01, 0.05), wood),
        _geom("box", (hx, hy, 0.004), (0, 0, 0.004), wood),
    ]
    fz, fw = DRAWER_FLOOR, 0.004
    iy, icy = DRAWER_INNER[1], DRAWER_INNER_CY
    wall_h = (DRAWER_WALL_TOP - fz) / 2
    drawer = [
        _geom("box", (0.086, iy + fw, 0.004), (0, icy, fz - 0.004), dark, mass="0.2"),
        _geom("box", (fw, iy, wall_h), (-0.084, icy, fz + wall_h), dark, mass="0.05"),
        _geom("box", (fw, iy, wall_h), (0.084, icy, fz + wall_h), dark, mass="0.05"),
        _geom("box", (0.086, fw, wall_h), (0, icy + iy + fw, fz + wall_h), dark, mass="0.05"),
        _geom("box", (0.095, 0.006, 0.044), (0, -0.084, 0.055), wood, mass="0.1"),
        _geom("box", (0.02, 0.015, 0.01), HANDLE_POS, metal, mass="0.02"),
    ]
    return (
        f'<body name="{name}" pos="0 0 0">{"".join(shell)}'
        f'<body name="{name}_drawer" pos="0 0 0">'
        f'<joint name="{name}_drawer_slide" type="slide" axis="0 -1 0" range="0 {DRAWER_TRAVEL}" '
        f'damping="8" frictionloss="0.5" armature="0.05"/>'
        f"{''.join(drawer)}</body></body>"
    )


def stove_body_xml(name: str) -> str:
    """MJCF of the stove: a base with a burner and a knob on a vertical hinge.

    The knob's joint ``{name}_knob_hinge`` reads the angle in radians (0 = off); the burner glows
    red while the stove is on (set by the env every step).
    """
    kx, ky, kz = KNOB_POS
    kh = (KNOB_TOP - kz - 0.001) / 2
    return (
        f'<body name="{name}" pos="0 0 0">'
        + _geom("box", (0.09, 0.09, 0.01), (0, 0, 0.01), "0.12 0.12 0.13 1")
        + _geom(
            "cylinder",
            (BURNER_RADIUS, 0.002),
            (BURNER_POS[0], BURNER_POS[1], 0.022),
            "0.3 0.3 0.3 1",
            name=f"{name}_burner",
        )
        + f'<body name="{name}_knob" pos="{kx} {ky} {kz + 0.001}">'
        f'<joint name="{name}_knob_hinge" type="hinge" axis="0 0 1" range="0 {KNOB_RANGE}" '
        f'damping="0.05" frictionloss="0.02" armature="0.002"/>'
        + _geom("cylinder", (0.012, kh), (0, 0, kh), "0.8 0.8 0.82 1", mass="0.02")
        + _geom(
            "box",
            (0.003, 0.013, 0.002),
            (0, -0.006, 2 * kh + 0.002),
            "0.8 0.1 0.1 1",
            contype="0",
            conaffinity="0",
            mass="0.001",
        )
        + "</body></body>"
    )


def basket_body_xml(name: str) -> str:
    """MJCF of an open basket fixed to the table: a floor and four low walls."""
    rgba = "0.6 0.42 0.2 1"
    ix, iy = BASKET_INNER
    w, hz = 0.005, BASKET_RIM / 2
    parts = [
        _geom("box", (ix + 2 * w, iy + 2 * w, BASKET_FLOOR / 2), (0, 0, BASKET_FLOOR / 2), rgba),
        _geom("box", (w, iy + 2 * w, hz), (-ix - w, 0, hz), rgba),
        _geom("box", (w, iy + 2 * w, hz), (ix + w, 0, hz), rgba),
        _geom("box", (ix, w, hz), (0, -iy - w, hz), rgba),
        _geom("box", (ix, w, hz), (0, iy + w, hz), rgba),
    ]
    return f'<body name="{name}" pos="0 0 0">{"".join(parts)}</body>'
