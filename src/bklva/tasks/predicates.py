"""What each predicate of the robot domain is, and how its value becomes known.

``visual`` predicates are read off the cameras every step, over the objects in
view; each carries the prompt text a vision-language model answers (from the
appendix of "Seeing is Believing"). ``sensed`` predicates are revealed only by
the observation action that looks at them (what is in a cup, a drawer, a
sealed box). ``robot`` predicates are the robot's own state, known without
looking. ``property`` predicates come with an object's type.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

from bklva.pddl.model import Domain
from bklva.pddl.reader import parse_domain


@dataclass(frozen=True)
class PredicateInfo:
    name: str
    kind: str  # "visual" | "sensed" | "robot" | "property"
    prompt: str = ""
    types: tuple[str, ...] = ()  # for "property": the object types it holds for


PREDICATES: dict[str, PredicateInfo] = {
    p.name: p
    for p in (
        PredicateInfo("on", "visual",
                      "This predicate describes when a movable object is on a flat surface. It conflicts with the object "
                      "being Inside a container. Please check the image and confirm the object is on the surface. If it's "
                      "truly on top (e.g., on a table or floor) and not inside something else, answer yes. Otherwise, answer no."),
        PredicateInfo("inside", "visual",
                      "Use this predicate when an object is inside a container and not just resting on a surface. If you "
                      "see the object's shape overlapping the container's interior, answer yes. If it's merely on top or "
                      "partially overlapping, answer no."),
        PredicateInfo("blocking", "visual",
                      "Check if one object is blocking the robot from accessing or viewing another. If so, answer yes; if "
                      "not, answer no."),
        PredicateInfo("notblocked", "visual",
                      "Confirm that no object is blocking the given object. If you see no obstruction, answer yes. "
                      "Otherwise, answer no."),
        PredicateInfo("notinsideanycontainer", "visual",
                      "This predicate is true if the object is not inside any container. If it is inside something, answer no."),
        # Where the hand camera is, the robot knows from its own arm; the prompt is kept for
        # perceivers that are asked anyway.
        PredicateInfo("inhandviewfromtop", "robot",
                      "Answer yes if the robot's camera is positioned above the movable object to see into it (e.g., "
                      "looking inside a cup). If unsure or the view is angled, answer no."),
        PredicateInfo("containerempty", "sensed",
                      "You believe the container is empty (e.g., you see only a single color inside). If it has contents "
                      "(multiple colors or visible items), answer no."),
        PredicateInfo("handempty", "robot"),
        PredicateInfo("holding", "robot"),
        PredicateInfo("reachable", "robot"),
        PredicateInfo("inhandview", "robot"),
        PredicateInfo("inview", "robot"),
        PredicateInfo("draweropen", "robot"),
        PredicateInfo("isplaceable", "property", types=("movable",)),
        PredicateInfo("iscup", "property", types=("cup",)),
        PredicateInfo("hasflattopsurface", "property", types=("surface", "scale")),
        PredicateInfo("isopencontainer", "property", types=("receptacle", "drawer")),
    )
}


# The domain's looks (bklva's agent-side "look again", not the paper's operators) at a visual fact,
# and at the position of an object not yet known to exist (``POSITION_LOOK``, which observes no
# atom): the baselines and RISE transition lists leave them out; environments answer them by a
# fresh view.
POSITION_LOOK = "lookatposition"
LOOK_SCHEMAS = frozenset({"observeon", "observeinside", "observenotblocked", "observenotinsideanycontainer",
                          POSITION_LOOK})


def domain_path() -> Path:
    """The robot domain's PDDL file inside the installed package."""
    return Path(str(resources.files("bklva") / "data" / "robot" / "domain.pddl"))


@lru_cache(maxsize=1)
def robot_domain() -> Domain:
    """The robot domain, read once."""
    path = domain_path()
    return parse_domain(path.read_text(), str(path))


@lru_cache(maxsize=1)
def planning_domain() -> Domain:
    """The robot domain the planner sees: without ``POSITION_LOOK``, which only the agent chooses
    (a look that changes nothing would only lengthen the planner's search)."""
    d = robot_domain()
    return dataclasses.replace(d, actions=tuple(a for a in d.actions if a.name != POSITION_LOOK))


def kind_of(pred: str) -> str | None:
    """The kind of a predicate ("visual", "sensed", "robot", "property"), None for one the domain lacks."""
    info = PREDICATES.get(pred)
    return None if info is None else info.kind


def of_kind(kind: str) -> tuple[str, ...]:
    return tuple(n for n, p in PREDICATES.items() if p.kind == kind)
