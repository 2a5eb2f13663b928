"""A generated task's hidden world: its objects, their true atoms, and where they stand."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field

from bklva.pddl.model import Atom, Formula
from bklva.tasks.predicates import LOOK_SCHEMAS, robot_domain
from bklva.tasks.scene import Body, SceneState, Viewpoint

ROBOT = "robot"


@dataclass(frozen=True)
class WorldObject:
    name: str
    type: str  # a type of the robot domain
    description: str  # what a detector would call it, e.g. "red cup"
    kind: str  # the renderer's body kind
    size: tuple[float, float, float]
    color: tuple[float, float, float]


@dataclass(frozen=True)
class World:
    """Everything the environment knows and the agent must discover."""

    task: str
    seed: int
    params: Mapping[str, int]
    objects: tuple[WorldObject, ...]
    atoms: frozenset[Atom]  # true initially; every other atom is false
    anchors: Mapping[str, tuple[float, float, float]]  # bottom-centre positions of immovable objects
    goal: Formula
    goal_text: str
    fully_observable: bool = False  # contents are visible without an observation action
    start_view: Viewpoint = field(default_factory=Viewpoint)

    def object(self, name: str) -> WorldObject:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(name)

    @property
    def types(self) -> dict[str, str]:
        out = {o.name: o.type for o in self.objects}
        out[ROBOT] = "robot"
        return out


def scene_state(world: World, state: frozenset[Atom], view: Viewpoint) -> SceneState:
    """Place every body of ``world`` as the atoms of ``state`` say."""
    objs = {o.name: o for o in world.objects}
    bodies: dict[str, Body] = {}
    drawer_open = {o.name: Atom("draweropen", (o.name,)) in state for o in world.objects if o.type == "drawer"}
    for name, pos in world.anchors.items():
        o = objs[name]
        bodies[name] = Body(name, o.kind, pos, o.size, o.color, open=drawer_open.get(name, False))
    held = None
    supports: dict[str, list[str]] = {}
    relation: dict[str, str] = {}
    for a in sorted(state):
        if a.pred in ("on", "inside") and a.args[0] in objs and a.args[1] in world.anchors:
            supports.setdefault(a.args[1], []).append(a.args[0])
            relation[a.args[0]] = a.pred
        elif a.pred == "holding":
            held = a.args[1]
    # Movables on a movable (a box on the scale holding nothing else) are not modelled.
    # Things stay where they were put: an object keeps its place on a support when others
    # arrive or leave (the layout is a function of the world's start, not of who is there now),
    # as on a real table - a body that shifted when its neighbour was taken would be a new
    # puzzle for data association that no robot faces.
    start: dict[str, list[str]] = {}
    for a in sorted(world.atoms):
        if a.pred in ("on", "inside") and a.args[0] in objs and a.args[1] in world.anchors:
            start.setdefault(a.args[1], []).append(a.args[0])
    movables = sorted({a.args[0] for a in world.atoms if a.pred in ("on", "inside") and a.args[0] in objs
                       and a.args[0] not in world.anchors})
    for support, items in supports.items():
        base = bodies[support]
        sx, sy, sz = base.size
        first = sorted(start.get(support, ()))
        later = [m for m in movables if m not in first]
        later += sorted(n for n in items if n not in first and n not in later)  # (held at the start)
        for name in sorted(items):
            o = objs[name]
            y = base.position[1]
            if name in first:  # the place it had at the start
                x = base.position[0] - sx / 2 + sx * (first.index(name) + 1) / (len(first) + 1)
            else:  # a place of its own among everything that could come here, behind the first row
                x = base.position[0] - sx / 2 + sx * (later.index(name) + 1) / (len(later) + 1)
                if first:
                    y += sy / 4
            if relation[name] == "on":
                z = base.position[2] + sz
            else:
                z = base.position[2] + 0.02  # resting on the container's floor
                if base.kind == "drawer" and base.open:
                    y -= sy  # the drawer is pulled out towards the robot
            visible = not (base.kind == "drawer" and not base.open)
            bodies[name] = Body(name, o.kind, (x, y, z), o.size, o.color, visible=visible,
                                filled=(o.type == "cup" and Atom("containerempty", (name,)) not in state))
    if held is not None and held not in bodies:
        o = objs[held]
        bodies[held] = Body(held, o.kind, (0.0, 0.0, 1.0), o.size, o.color,
                            filled=(o.type == "cup" and Atom("containerempty", (held,)) not in state))
    target = view.target if view.target in bodies else None
    if target is None and view.point is not None:
        back = 1.2 if view.mode == "body" else 0.6  # stand back, as for a view of a body
        robot = (float(view.point[0]), float(view.point[1]) - back)
    elif target is None:
        # Stand back far enough for the body camera (about 75 degrees across) to frame every body.
        xs = [b.position[0] for b in bodies.values()] or [0.0]
        span = max(xs) - min(xs) + 1.0
        robot = ((min(xs) + max(xs)) / 2, 1.0 - max(1.6, span / 1.4))
    else:
        t = bodies[target].position
        back = 1.2 if view.mode == "body" else 0.6
        robot = (t[0], t[1] - back)
    ordered = tuple(bodies[n] for n in sorted(bodies))
    return SceneState(ordered, robot, held)


def sensed_atoms(world: World) -> frozenset[Atom]:
    """Every ground atom some observation action of the domain can reveal, over the world's objects."""
    return sensable_atoms(world.types)


def sensable_atoms(types: dict[str, str]) -> frozenset[Atom]:
    """Every ground atom some observation action of the robot domain can reveal, over typed objects."""
    domain = robot_domain()
    out = set()
    for act in domain.actions:
        if act.observe is None or act.name in LOOK_SCHEMAS:
            continue  # looks at visual facts reveal nothing hidden
        ptypes = dict(act.params)
        choices = [[o for o, t in types.items() if domain.is_subtype(t, ptypes.get(arg, "object"))] if arg.startswith("?") else [arg]
                   for arg in act.observe.args]
        out.update(Atom(act.observe.pred, combo) for combo in itertools.product(*choices))
    return frozenset(out)
