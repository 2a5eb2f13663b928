"""The simulated robot environment of the generated tasks.

The hidden world is a set of true atoms over the task's objects, stepped by the
robot domain's own dynamics (an action whose precondition does not hold in the
world is an illegal transition). After each step the scene is rendered from the
robot's viewpoint; the observation carries the camera frames and the robot's
knowledge of itself. The simulator's segmentation and the true value of what the
views show go to the oracle channel (``oracle_channel()``), for the oracle
perceiver only; the agent's own names are declared through ``resolve``.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass

from bklva.envs.names import NameBinding, Place, identity_scores, named_truth
from bklva.envs.render import Renderer
from bklva.tasks.scene import Viewpoint
from bklva.envs.visibility import start_framing, visible_bodies
from bklva.errors import BklvaError
from bklva.observation import Masks, Observation, OracleChannel, OracleView, Referent, StepInfo
from bklva.pddl.ground import GroundAction, GroundTask, applicable, apply, ground, holds
from bklva.pddl.model import Atom, ContingentTask, Problem
from bklva.tasks import make_world, robot_domain
from bklva.tasks.predicates import LOOK_SCHEMAS, POSITION_LOOK, PREDICATES
from bklva.tasks.world import ROBOT, World, scene_state, sensed_atoms

# Which action moves the robot's eyes where.
_VIEW_OF = {
    "movetoreachobject": "body",
    "movetobodyviewobject": "body",
    "movetohandviewobject": "hand",
    "movetohandviewobjectfromtop": "hand_top",
}


def next_view(action: GroundAction, view: Viewpoint) -> Viewpoint:
    """Where the robot looks after ``action``: moves turn its eyes; handling a drawer puts the
    hand camera on it (so what an opened drawer holds comes into view); other actions leave it."""
    mode = _VIEW_OF.get(action.schema)
    if mode is None and action.schema in _DRAWER_ACTIONS:
        return Viewpoint("hand", action.args[-1])
    return view if mode is None else Viewpoint(mode, action.args[-1])


_DRAWER_ACTIONS = ("opendrawer", "closedrawer", "observedrawercontent")


@dataclass(frozen=True)
class EnvConfig:
    width: int = 320
    height: int = 240
    render: bool = True  # False: no images; visibility from the cameras' frusta and occlusion (fast sweeps)
    min_pixels: int = 12
    # The agent names the objects it finds (a model detector): observations then speak only of the
    # names it declared (``resolve``), never the world's, not even before its first declaration.
    agent_names: bool = False
    # Where the start views at width x height leave out an object the task starts with, the cameras
    # may take a larger resolution (``visibility.start_framing``). False keeps width x height
    # whatever they show: an observation space of fixed shape (the Gymnasium envs) needs that.
    sharper: bool = True


def world_task(world: World) -> GroundTask:
    """The ground task of the whole hidden world (every object, every atom known)."""
    domain = robot_domain()
    # Sensed atoms stay fluents (declared uncertain) so that observation actions survive grounding.
    sensed = sensed_atoms(world)
    problem = Problem(f"{world.task}-{world.seed}", domain.name, world.types, world.atoms - sensed, sensed, (), world.goal)
    return ground(ContingentTask(domain, problem, {**domain.constants, **world.types}))


class RobotEnv:
    """``reset(seed=...)`` / ``step(action)`` over one generated task."""

    def __init__(self, task: str, sizes: dict[str, int] | None = None, config: EnvConfig | None = None):
        self.task = task
        self.sizes = dict(sizes or {})
        self.config = config or EnvConfig()
        self._renderer = None
        self.world: World | None = None
        self._names = NameBinding(robot_domain().is_subtype)
        self._oracle = OracleChannel()
        self._truth: dict[Atom, bool] = {}  # the current observation's oracle truth, in the world's names
        self._masks: tuple[Masks, ...] = ()
        self._objects: dict[str, tuple[str, str]] = {}

    # -- interface -------------------------------------------------------------------

    def reset(self, *, seed: int | None = None) -> Observation:
        self.world = make_world(self.task, 0 if seed is None else seed, self.sizes)
        self._g = world_task(self.world)
        self._state = frozenset(self.world.atoms)
        # The start views show every object the task starts with (a wider view, or sharper cameras).
        self._view, self._camera = start_framing(self.world, width=self.config.width, height=self.config.height,
                                                 min_pixels=self.config.min_pixels,
                                                 **({} if self.config.sharper else {"resolutions": ()}))
        self._seen: set[str] = set()
        self._sensable = frozenset(a.observe for a in self._g.actions
                                   if a.observe is not None and PREDICATES[a.observe.pred].kind == "sensed")
        self._names.clear(self.config.agent_names)
        self._position_looks: dict[str, int] = {}
        return self._observe(None)

    def step(self, action: str) -> tuple[Observation, StepInfo]:
        if self.world is None:
            raise BklvaError("step() before reset()")
        at = self._position_look(action)
        if at is not None:
            return at
        # The agent's own names become the world's bodies, by the positions it declared.
        named, back, why = self._names.action(action)
        if named is None:
            return self._observe(None), StepInfo(False, why)
        # Reasons quote the action as the agent said it: its names, never the world's.
        said, action = action, named
        look = _look(action, self.world.types)
        if look is not None:
            # A look at a visual fact changes nothing in the world: the body camera turns to
            # the object and the views are rendered (and asked) afresh.
            self._view = Viewpoint("body", look.args[0])
            return self._observe(look, back), StepInfo(True)
        ga = self._g.by_name.get(action)
        if ga is None:
            # Grounding drops actions whose precondition can never hold in this world
            # (picking a full cup): they are illegal, not unknown.
            reason = self._unknown_reason(action, said)
            return self._observe(None), StepInfo(False, reason)
        if not applicable(ga, self._state):
            return self._observe(None), StepInfo(False, f"{said}: its precondition does not hold in the world")
        if ga.observe is None:
            self._state = apply(ga, self._state)
        self._view = next_view(ga, self._view)
        return self._observe(ga.observe, back), StepInfo(True)

    def legal(self, action: str) -> bool:
        """Whether ``step(action)`` would be legal now (the same decision, without acting); it reads the
        true state (for evaluation and the Gymnasium legality mask, never for the agent)."""
        if self.world is None:
            return False
        action = self._names.action(action)[0]
        if action is None:
            return False
        if _look(action, self.world.types) is not None:
            return True
        ga = self._g.by_name.get(action)
        return ga is not None and applicable(ga, self._state)

    def _position_look(self, action: str) -> tuple[Observation, StepInfo] | None:
        """``(lookatposition robot NAME)``: the cameras turn to the position the agent declared for NAME,
        bound to a body or not (a phantom's position is a place like any other); None for any
        other action."""
        parts = action.strip().strip("()").split()
        if not parts or parts[0] != POSITION_LOOK:
            return None
        if len(parts) != 3 or parts[1] != ROBOT:
            return self._observe(None), StepInfo(False, f"{action}: wrong arguments for {POSITION_LOOK}")
        name = parts[2]
        ref = self._names.referents.get(name) if self._names.active else None
        if ref is None and not self._names.active and name in self.world.types:
            # The world's own names (the simulator's masks): the body is where the name says.
            self._view = Viewpoint("body", name)
            return self._observe(None), StepInfo(True)
        if ref is None:
            return self._observe(None), StepInfo(False, f"{action}: {name} is not an object the agent has declared")
        if ref.position is None:
            return self._observe(None), StepInfo(False, f"{action}: the agent holds no position for {name}")
        # Both cameras on it: the hand's from close by and above (into a drawer or a box), where
        # the gripper is free, else the body camera alone; a second look at the same name from the
        # body's viewpoint (the same view twice would show nothing new).
        free = Atom("handempty", (ROBOT,)) in self._state
        n = self._position_looks[name] = self._position_looks.get(name, 0) + 1
        self._view = Viewpoint("hand" if free and n % 2 else "body", None, tuple(float(x) for x in ref.position))
        return self._observe(None, {}), StepInfo(True)

    def resolve(self, referents: Mapping[str, Referent]) -> frozenset[Atom]:
        """Bind the agent's names to bodies by the positions it holds; the robot's self-knowledge over them."""
        if self.world is None:
            raise BklvaError("resolve() before reset()")
        places, held = self.places()
        supports = {a.args[0]: a.args[1] for a in self._state if a.pred in ("on", "inside")}
        self._names.declare({n: r if isinstance(r, Referent) else Referent(*r) for n, r in referents.items()},
                            places, self.world.types, held, supports)
        self._publish()  # the oracle's truth, read through the names just declared
        mine = frozenset(a for a in self._state if PREDICATES.get(a.pred) and PREDICATES[a.pred].kind == "robot")
        return self._names.facts(mine)

    def oracle_channel(self) -> OracleChannel:
        """The simulator's view of each observation, for the oracle perceiver only (updated every step)."""
        return self._oracle

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- for evaluation only (the agent never calls these) ---------------------------------

    def goal_reached(self) -> bool:
        return holds(self._g.goal, self._state)

    @property
    def hidden_state(self) -> frozenset[Atom]:
        return self._state

    # -- internals ---------------------------------------------------------------------

    def _unknown_reason(self, action: str, said: str) -> str:
        parts = action.strip("()").split()
        domain = robot_domain()
        if not parts or parts[0] not in {a.name for a in domain.actions}:
            return f"{said}: no such action in the robot domain"
        schema = domain.action(parts[0])
        types = self.world.types
        if len(parts) - 1 != len(schema.params) or any(p not in types for p in parts[1:]):
            return f"{said}: wrong arguments for {schema.name}"
        return f"{said}: its precondition can never hold in this world"

    def places(self) -> tuple[dict[str, Place], str | None]:
        """Every body's box in the world frame now, and the body in the gripper (for name resolution)."""
        scene = scene_state(self.world, self._state, self._view)
        out = {}
        for b in scene.bodies:
            x, y, z = b.position
            sx, sy, sz = b.size
            if b.kind == "drawer" and b.open:
                y -= sy  # pulled out towards the robot
            out[b.name] = Place(b.name, self.world.types[b.name], (x, y, z + sz / 2), (sx / 2, sy / 2, sz / 2))
        return out, scene.held

    def identities(self) -> dict:
        """Association precision and recall of this episode's names (evaluation only)."""
        return identity_scores(self._names.history, {n for n in self._seen if n != ROBOT})

    def resolve_name(self, name: str) -> str | None:
        """The body an agent name refers to now (evaluation only), None for a phantom."""
        return self._names.to_world(name)

    def _observe(self, sensed: Atom | None, back: dict[str, str] | None = None) -> Observation:
        obs, view = self._observe_world(sensed)
        self._truth, self._masks, self._objects = dict(view.ground_truth), view.masks, dict(view.objects)
        self._publish()
        return self._names.observation(obs, back)

    def _publish(self) -> None:
        self._oracle.update(OracleView(self._masks, named_truth(self._truth, self._names), self._objects))

    def _observe_world(self, sensed: Atom | None) -> tuple[Observation, OracleView]:
        world = self.world
        scene = scene_state(world, self._state, self._view)
        cameras: tuple = ()
        masks: tuple[Masks, ...] = ()
        if self.config.render:
            if self._renderer is not None and (self._renderer.width, self._renderer.height) != self._camera:
                self._renderer.close()
                self._renderer = None
            if self._renderer is None:
                self._renderer = Renderer(*self._camera)
            rendered = self._renderer.render(scene, self._view)
            cameras = tuple(v.frame for v in rendered)
            masks = tuple(v.masks for v in rendered)
            visible = set()
            for m in masks:
                visible |= {n for n in m.visible_objects(self.config.min_pixels) if ":" not in n}
        else:
            # Without images, what is in view still follows from where the cameras point:
            # their frusta and what stands in front of what, as in the rendered masks.
            views = visible_bodies(scene, self._view, width=self._camera[0], height=self._camera[1],
                                   min_pixels=self.config.min_pixels)
            visible = set().union(*views.values())
        if scene.held:
            visible.add(scene.held)
        self._seen |= visible
        return build_observation(world.types, {o.name: o.description for o in world.objects}, self._state,
                                 visible, self._seen, cameras, sensed,
                                 self._sensable if world.fully_observable else frozenset(), masks)


def _look(action: str, types: dict[str, str]) -> Atom | None:
    """The visual atom a look action (``LOOK_SCHEMAS``) observes, or None for any other action."""
    parts = action.strip().strip("()").split()
    if not parts or parts[0] not in LOOK_SCHEMAS:
        return None
    domain = robot_domain()
    schema = domain.action(parts[0])
    if schema.observe is None:
        return None  # a look at a position observes no atom (``RobotEnv._position_look``)
    args = parts[1:]
    if len(args) != len(schema.params) or any(
            a not in types or not domain.is_subtype(types[a], t) for a, (_, t) in zip(args, schema.params)):
        return None  # malformed: judged like any unknown action
    return schema.observe.substitute({v: a for (v, _), a in zip(schema.params, args)})


def build_observation(
    types: dict[str, str],
    descriptions: dict[str, str],
    state: frozenset[Atom],
    visible: set[str],
    seen: set[str],
    cameras: tuple,
    sensed: Atom | None,
    shown_contents: frozenset[Atom] = frozenset(),
    masks: tuple[Masks, ...] = (),
) -> tuple[Observation, OracleView]:
    """The observation of a world ``state`` when ``visible`` objects are in view, and its oracle view.

    Shared by every environment that holds a hidden world (simulated scenes, RISE
    datasets). The observation: the cameras, the robot's self-knowledge over objects it has
    ``seen``, the sensed atom of this step's observation action. The oracle view: ``masks``,
    the truth of every visual predicate over visible objects, of the sensed atom, and of
    ``shown_contents`` (sensed atoms a fully observable task shows without observing) over
    visible objects, and the visible objects' types and descriptions.
    """
    domain = robot_domain()
    known = set(seen) | {ROBOT}
    facts = frozenset(a for a in state
                      if PREDICATES.get(a.pred) and PREDICATES[a.pred].kind == "robot" and set(a.args) <= known)
    truth: dict[Atom, bool] = {}
    in_view = sorted(set(visible) | {ROBOT})
    for name, info in PREDICATES.items():
        if info.kind != "visual":
            continue
        pools = [[n for n in in_view if domain.is_subtype(types[n], t)] for t in domain.predicates[name]]
        for combo in itertools.product(*pools):
            atom = Atom(name, combo)
            truth[atom] = atom in state
    if sensed is not None:
        truth[sensed] = sensed in state
    for atom in shown_contents:
        if set(atom.args) <= set(visible):
            truth[atom] = atom in state
    objects = {n: (types[n], descriptions[n]) for n in sorted(visible) if n in descriptions}
    return (Observation(cameras, facts, sensed, shows_contents=bool(shown_contents)),
            OracleView(masks, truth, objects))
