"""Geometry of a generated scene at one moment, as the renderer needs it.

The symbolic world (atoms) decides where things are; the task's layout turns
that into bodies with positions. The renderer draws a ``SceneState`` from a
``Viewpoint`` and knows nothing of predicates.
"""

from __future__ import annotations

from dataclasses import dataclass

BODY_KINDS = ("table", "cabinet", "drawer", "box", "bin", "scale", "cup", "block", "sealedbox")


@dataclass(frozen=True)
class Body:
    """One object in the scene.

    ``position``: world coordinates of the centre of the body's bottom face, metres
    (z up, the floor at z = 0). ``size``: extents along x, y, z. ``visible=False``
    keeps the body out of every view (inside a closed drawer or a sealed box).
    Drawers: ``open`` pulls the drawer out of its cabinet along -y by its depth.
    Cups: ``filled`` puts a content disk of ``fill_color`` inside, below the rim, so
    that only a view from above shows it. Containers that hold other bodies
    (box, bin, drawer, cup) are open at the top.
    """

    name: str
    kind: str
    position: tuple[float, float, float]
    size: tuple[float, float, float]
    color: tuple[float, float, float]
    visible: bool = True
    open: bool = False
    filled: bool = False
    fill_color: tuple[float, float, float] = (0.45, 0.25, 0.1)


@dataclass(frozen=True)
class SceneState:
    bodies: tuple[Body, ...]
    robot_position: tuple[float, float]  # base position on the floor; the body camera is mounted at 0.8 m
    held: str | None = None  # a held body is drawn in front of the hand camera, whatever its position says

    def body(self, name: str) -> Body:
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(name)


@dataclass(frozen=True)
class Viewpoint:
    """Where the robot looks.

    ``mode``: ``"body"`` (standing back, the body camera faces ``target``),
    ``"hand"`` (the hand camera close to ``target`` from the side, about 45 degrees down)
    or ``"hand_top"`` (the hand camera straight above ``target``, looking down into it).
    ``target=None`` faces the centre of the scene, or ``point`` where one is given: a position
    (world frame, metres) the cameras face in the same modes, whether anything is there or
    not (a look at where the agent believes an object may be).
    """

    mode: str = "body"
    target: str | None = None
    point: tuple[float, float, float] | None = None
