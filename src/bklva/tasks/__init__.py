"""The paper's robot tasks, registered by name, generated from a seed.

>>> from bklva.tasks import make_world, TASKS
>>> world = make_world("drawer-cleaning", seed=3, sizes={"drawers": 2})
"""

from __future__ import annotations

import numpy as np

from bklva.errors import BklvaError, did_you_mean
from bklva.pddl.model import Atom
from bklva.pddl.reader import parse_formula
from bklva.tasks.library import TASKS, TaskSpec, property_atoms
from bklva.tasks.predicates import PREDICATES, robot_domain
from bklva.tasks.world import ROBOT, World, WorldObject, scene_state


def task_spec(name: str) -> TaskSpec:
    if name not in TASKS:
        raise BklvaError(f"unknown task {name!r}{did_you_mean(name, TASKS)}; known tasks: {', '.join(TASKS)}")
    return TASKS[name]


def resolve_sizes(spec: TaskSpec, sizes: dict[str, int] | None) -> dict[str, int]:
    params = dict(spec.params)
    for key, value in (sizes or {}).items():
        if key not in spec.params:
            raise BklvaError(f"task {spec.name!r} has no size {key!r}{did_you_mean(key, spec.params)}; "
                             f"its sizes: {', '.join(spec.params)}")
        lo, hi = spec.limits[key]
        if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:  # True is no size
            raise BklvaError(f"size {key}={value} of task {spec.name!r} must be an integer from {lo} to {hi}")
        params[key] = value
    return params


def task_goal(name: str):
    """The task's formal goal, lifted: what the agent is told (it names only public objects)."""
    spec = task_spec(name)
    return parse_formula(spec.goal_pddl, robot_domain(), {**spec.named, ROBOT: "robot"}, f"<goal of {name}>")


def make_world(name: str, seed: int = 0, sizes: dict[str, int] | None = None) -> World:
    """Generate the hidden world of task ``name``; the same seed and sizes give the same world."""
    spec = task_spec(name)
    params = resolve_sizes(spec, sizes)
    rng = np.random.default_rng(seed)
    objects, atoms, anchors, view = spec.build(spec, rng, params)
    domain = robot_domain()
    atoms = set(atoms) | property_atoms(objects, domain)
    # Everything visible starts unblocked; what lies in a closed drawer is blocked by it.
    in_drawer = {a.args[0] for a in atoms if a.pred == "inside" and any(
        o.name == a.args[1] and o.type == "drawer" for o in objects)}
    atoms |= {Atom("notblocked", (o.name,)) for o in objects if o.name not in in_drawer}
    goal = task_goal(name)
    return World(name, seed, params, tuple(objects), frozenset(atoms), anchors, goal, spec.goal_text,
                 spec.fully_observable, view)


__all__ = ["TASKS", "TaskSpec", "World", "WorldObject", "PREDICATES", "make_world", "robot_domain", "scene_state", "task_goal", "task_spec"]
