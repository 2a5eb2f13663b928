"""Data association for detections a model made: which believed object each one is, or a new one.

A model detector proposes no names. Each detection (type, description, 3D position,
rough extent) is matched to the belief's objects in one pass:

* **gating** - only objects of the same type (and, where both have one, the same
  description), within ``GATE`` metres (a wider gate for immovables, whose detected point
  may lie anywhere on a large face; wider again by the support's extent for an object whose
  position is *predicted*: where the agent put it, not yet seen there);
* **one to one, least total distance** - an optimal assignment over the gated pairs
  (``scipy.optimize.linear_sum_assignment``), each object and each detection used once;
* **not expected, not duplicated** - an object in the gripper is not matched by position; a
  detection close to the hand camera of the held object's type is the held object. An
  object believed inside a drawer that is not open is not expected to be seen;
* **new objects** get the agent's own names: the goal's name for an object it names
  (``box1`` for the goal's box, when the first receptacle is found), else the type and the
  next free number (``cup1``, ``cup2``, ...);
* **misses are evidence** - a positioned object not re-seen while some camera should see it
  (it projects into the image, in front of what the depth shows there) counts a miss, once
  per view (the same images again are not a second, independent miss). An
  object seen once and missed ``MISS_LIMIT`` times is dropped as a false detection (unless
  the goal names it; with an existence model, below, its existence decides instead); a movable missed more often than that loses its position (the next
  unmatched detection of its type re-acquires it rather than making a duplicate);
* **existence is a belief** (``bklva.belief.objects.ExistenceModel``) - a new object is
  founded at the detector's score or the stated prior (each camera that saw it at once, after
  the first, a hit); every later distinct view that shows it adds ``hit``, every distinct
  view that should show it and does not adds ``against``; an object whose existence falls to
  the floor (``floor``: known not to exist at the agent's confidence) is dropped as a
  phantom, the reason in ``Association.why_dropped``. A new object gets the goal's name only
  once its existence is known (a tentative one gets the agent's own name). Under this model
  (a detector that makes false points):

  - every view that counted is kept, so a view seen before counts nothing, whatever views
    came between (the same images give the same false point again);
  - a sighting weighs ``ExistenceModel.hit_at`` its distance: beyond a small object's gate, a
    point elsewhere on a large face is weak evidence (a false point lands within a distance
    with a probability that grows with the area it takes up), and it does not move a large
    body's estimate (it may be another body's);
  - an object known to exist and missed back below a first detection's odds is tentative
    again (``doubted``), out of the planner's task until a view shows it;
  - an object the agent put down keeps its predicted place until two distinct views agree on
    where it is (``BeliefObject.candidate``): a false point inside its wide gate would
    otherwise take its name.

Every decision is recorded (``Association.decisions``) for the episode record.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from types import MappingProxyType

import numpy as np

from bklva.belief.evidence import probability
from bklva.belief.objects import CERTAIN, Association, BeliefObject, ExistenceModel
from bklva.observation import Referent
from bklva.pddl.model import Atom, subformulas
from bklva.perception.base import Detection
from bklva.perception.pointing import MERGE_RADIUS, type_distance
from bklva.tasks import robot_domain
from bklva.tasks.world import ROBOT

# Metres: a movable is where it was seen, or close (others on its support shift a little when one
# is taken away); a large body's detected point may lie anywhere on a face; a drawer moves out by
# its depth when opened.
GATE = {"movable": 0.2, "drawer": 0.55, "scale": 0.35, "receptacle": 0.6, "surface": 0.8}
HAND_RADIUS = 0.35  # a detection this close to the hand camera, of the held object's type, is the held object
MISS_LIMIT = 2
OCCLUSION_MARGIN = 0.08  # metres: depth this much nearer than the object hides it


def _kind(typ: str) -> str:
    return "movable" if robot_domain().is_subtype(typ, "movable") else "immovable"


def expected_in_view(frame, position, margin_px: int = 4) -> bool:
    """Whether a camera should see a point: in front, inside the image, not behind what the depth shows."""
    if position is None or frame.depth is None or frame.depth.size == 0:
        return False
    try:
        cam = np.linalg.inv(frame.pose) @ np.array([*position, 1.0])
    except np.linalg.LinAlgError:
        return False
    z = float(cam[2])
    if z < 0.1:
        return False
    k = frame.intrinsics
    u, v = k[0, 0] * cam[0] / z + k[0, 2], k[1, 1] * cam[1] / z + k[1, 2]
    h, w = frame.depth.shape
    if not (margin_px <= u < w - margin_px and margin_px <= v < h - margin_px):
        return False
    d = float(frame.depth[int(v), int(u)])
    return d <= 0.0 or d >= z - OCCLUSION_MARGIN


SHOWN_PX = 4  # pixels: the least projected radius of an object a view can be said to show whole


def shows_whole(frame, position, extent: float | None) -> bool:
    """Whether a camera should show an object whole: ``expected_in_view``, and 1.5 times its extent
    (radius, metres; at least 0.05) inside the image and at least ``SHOWN_PX`` pixels across.

    Evidence about existence asks this stricter question: a detector places no small object
    cut by the image edge nor one a few pixels wide, so missing it there says nothing."""
    if not expected_in_view(frame, position):
        return False
    cam = np.linalg.inv(frame.pose) @ np.array([*position, 1.0])
    z = float(cam[2])
    k = frame.intrinsics
    r = float(k[0, 0]) * 1.5 * max(extent or 0.0, 0.05) / z  # the extent is half a 10-90 % span: room around it
    u, v = k[0, 0] * cam[0] / z + k[0, 2], k[1, 1] * cam[1] / z + k[1, 2]
    h, w = frame.depth.shape
    return r >= SHOWN_PX and r <= u < w - r and r <= v < h - r


POINTED_PX = 30  # pixels: a rejected point this close to where an object projects was pointed at it


def _pointed_at(p: _Pass, frame, o: BeliefObject) -> bool:
    """Whether the detector pointed near ``o`` in ``frame`` and rejected the point (its mask failed)."""
    near = [r for r in p.pointed if r.get("camera") == frame.name and r.get("type") == o.type]
    if not near:
        return False
    cam = np.linalg.inv(frame.pose) @ np.array([*o.position, 1.0])
    k = frame.intrinsics
    u, v = k[0, 0] * cam[0] / cam[2] + k[0, 2], k[1, 1] * cam[1] / cam[2] + k[1, 2]
    return any(math.hypot(float(r["u"]) - u, float(r["v"]) - v) <= POINTED_PX for r in near)


def agent_name(typ: str, taken: set[str]) -> str:
    k = 1
    while f"{typ}{k}" in taken:
        k += 1
    return f"{typ}{k}"


@dataclass
class _Pass:
    """One association pass's working state: the objects as they are being updated, what is matched."""

    objs: dict[str, BeliefObject]
    order: list[str]  # the objects' order, new ones appended
    held: set[str]
    shut_in: set[str]  # believed inside a drawer that is not open: not expected to be seen
    support: dict[str, str]  # object -> what it is believed on or inside
    decisions: list[dict] = field(default_factory=list)
    matched: dict[str, int] = field(default_factory=dict)  # object -> detection index
    used: set[int] = field(default_factory=set)  # detections accounted for
    new: list[str] = field(default_factory=list)
    existence: ExistenceModel = CERTAIN
    known: float = math.inf  # existence log-odds an object needs to count as known to exist
    why_dropped: dict[str, str] = field(default_factory=dict)
    pointed: list = field(default_factory=list)  # rejected points: (camera, type, u, v)


def associate_unnamed(objects: Sequence, detections: Sequence[Detection], step: int, *, belief=None, cameras=(),
                      named: Mapping[str, str], existence: ExistenceModel = CERTAIN,
                      known: float = math.inf, pointed: Sequence[Mapping] = ()) -> Association:
    """Associate detections without names with the believed ``objects`` (see the module's description).

    ``existence``: how detections weigh as evidence of existence (default: every detection is
    an object); ``known``: the existence log-odds that counts as known (``threshold(confidence)``),
    its negation the floor below which an object is dropped as a phantom; ``pointed``: points the
    detector rejected (``camera``, ``type``, ``u``, ``v``): one near where an object projects is
    the detector pointing at it, so not seeing it there is no evidence against it."""
    p = _start(objects, belief)
    p.existence, p.known = existence, known
    p.pointed = [r for r in pointed if "u" in r and "v" in r]
    _predict_put_down(p)
    in_hand = _held_in_hand(p, detections, cameras)
    _assign(p, _gated_pairs(p, detections, in_hand))
    _unmatched(p, detections, step, named, cameras)
    _refine_matched(p, detections, cameras)
    dropped = _count_misses(p, cameras, named)
    alias = {f"#{i}": name for name, i in p.matched.items() if name in p.objs}
    visible = tuple(sorted({n for n in p.matched if n in p.objs} | {n for n in p.held if n in p.objs}))
    final = tuple(p.objs[n] for n in p.order if n in p.objs)
    return Association(final, MappingProxyType(alias), tuple(p.new), visible, tuple(p.decisions), tuple(dropped),
                       MappingProxyType(dict(p.why_dropped)))


def _view_key(frames) -> str:
    """Which view a set of camera frames is (their poses): the same view again is no new evidence."""
    return ";".join(f"{f.name}:" + ",".join(f"{x:.2f}" for x in np.asarray(f.pose)[:3].ravel()) for f in frames)


VIEWS_SEP = "|"  # between the view keys an object keeps (a key holds no such character)


def _views(kept: str) -> set[str]:
    """The views an object's evidence already counted (``BeliefObject.seen_view`` / ``missed_view``)."""
    return set(kept.split(VIEWS_SEP)) if kept else set()


def _add_view(kept: str, view: str) -> str:
    return view if not kept else kept if view in _views(kept) else kept + VIEWS_SEP + view


def _start(objects: Sequence, belief) -> _Pass:
    """The pass's state from the believed objects: what is held, what lies where, what is shut in."""
    objs = {o.name: o for o in objects}
    facts = belief.facts if belief is not None else frozenset()
    known = belief.known_true if belief is not None else frozenset()
    held = {a.args[1] for a in facts if a.pred == "holding"}
    open_drawers = {a.args[0] for a in facts if a.pred == "draweropen"}
    shut_in = set()
    support: dict[str, str] = {}
    for a in known:
        if a.pred in ("on", "inside") and a.args[0] in objs:
            support[a.args[0]] = a.args[1]
            s = objs.get(a.args[1])
            if a.pred == "inside" and s is not None and s.type == "drawer" and a.args[1] not in open_drawers:
                shut_in.add(a.args[0])
    return _Pass(objs, [o.name for o in objects], held, shut_in, support)


def _predict_put_down(p: _Pass) -> None:
    """Where the agent put what it let go of: on (or in) the support it believes, until seen there."""
    objs, support = p.objs, p.support
    for name, o in list(objs.items()):
        if name in p.held:
            if o.position is not None or o.predicted or o.candidate:
                objs[name] = replace(o, position=None, predicted=False, candidate=())
            continue
        if o.position is None and name in support and objs.get(support[name]) is not None:
            s = objs[support[name]]
            if s.position is not None:
                # The support's own gate is how far from its detected point something on it may be.
                objs[name] = replace(o, position=s.position, predicted=True, extent=GATE.get(s.type, 0.45))
                p.decisions.append({"decision": "predicted", "object": name,
                                    "note": f"placed at {support[name]}: expected near its position"})


def _held_in_hand(p: _Pass, detections: Sequence[Detection], cameras) -> set[int]:
    """The detections that are the held object: seen close to the hand camera, of the held type."""
    hand = None
    for f in cameras:
        if f.name == "hand":
            hand = tuple(float(x) for x in f.pose[:3, 3])
    # What the gripper holds is seen close to the hand camera: every such point of the held type is
    # the held object (two cameras may point at it), never a new object nor another one.
    in_hand: set[int] = set()
    for i, d in enumerate(detections):
        if d.position is None or hand is None or math.dist(hand, d.position) > HAND_RADIUS:
            continue
        h = next((n for n in sorted(p.held) if p.objs.get(n) is not None and p.objs[n].type == d.type), None)
        if h is not None:
            in_hand.add(i)
            p.decisions.append({"decision": "held", "detection": i, "object": h,
                                "note": "seen in the hand: the held object, not a new one"})
            # In the gripper: it exists (the environment let the robot pick it).
            p.objs[h] = replace(p.objs[h], sightings=p.objs[h].sightings + 1, existence=math.inf, confirmed=True)
    p.used |= in_hand
    return in_hand


def _gated_pairs(p: _Pass, detections: Sequence[Detection], in_hand: set[int]) -> list[tuple[float, int, str, float]]:
    """(distance, detection, object, gate) for each detection within an expected object's gate."""
    pairs = []
    for i, d in enumerate(detections):
        if d.position is None or i in in_hand:
            continue
        for name, o in p.objs.items():
            if name in p.held or name in p.shut_in or o.position is None or o.type != d.type:
                continue
            if o.description and d.description and o.description != d.description:
                continue
            gate = GATE.get(o.type, GATE[_kind(o.type)] if _kind(o.type) == "movable" else 0.45) + ((o.extent or 0.0) if o.predicted else 0.0)
            dist = type_distance(o.position, d.position, o.type)
            if dist <= gate:
                pairs.append((dist, i, name, gate))
    return pairs


def _assign(p: _Pass, pairs: list[tuple[float, int, str, float]]) -> None:
    """Match one to one, least total distance over the gated pairs (SciPy's assignment solver).

    When the objects on a support shift, nearest-first alone can swap two of a kind. Each distance
    counts in units of its object's gate: an object just put down somewhere is expected only
    roughly where its support was seen, one that has stayed put precisely where it was.
    """
    if not pairs:
        return
    dets = sorted({i for _, i, _, _ in pairs})
    names = sorted({n for _, _, n, _ in pairs})
    far = {(name, i): dist for dist, i, name, _ in pairs}
    big = 1e6
    cost = np.full((len(names), len(dets)), big)
    for dist, i, name, gate in pairs:
        cost[names.index(name), dets.index(i)] = dist / gate
    from scipy.optimize import linear_sum_assignment  # heavy (about 0.6 s): loaded at the first assignment

    for r, c in zip(*linear_sum_assignment(cost)):
        if cost[r, c] >= big:
            continue
        name, i = names[r], dets[c]
        p.used.add(i)
        p.matched[name] = i
        p.decisions.append({"decision": "matched", "detection": i, "object": name,
                            "distance": round(float(far[(name, i)]), 3)})


def _unmatched(p: _Pass, detections: Sequence[Detection], step: int, named: Mapping[str, str], cameras=()) -> None:
    """Each detection left over: another point on a body matched, a lost object found again, or a new one."""
    objs, matched = p.objs, p.matched
    taken = set(objs) | set(named) | {ROBOT}
    for i, d in enumerate(detections):
        if i in p.used:
            continue
        if d.position is None:
            p.decisions.append({"decision": "ignored", "detection": i, "note": "no position (no depth at the point)"})
            continue
        if _kind(d.type) == "immovable":
            # A large body seen from elsewhere is pointed at elsewhere on it: a second point near one
            # already matched this step (it existed before) is that body, not a new one.
            near = [(type_distance(objs[n].position, d.position, d.type), n) for n in matched
                    if n in objs and n not in p.new and objs[n].type == d.type and objs[n].position is not None]
            near = [x for x in near if x[0] <= 1.5 * GATE.get(d.type, 0.45)]
            if near:
                dist, n = min(near)
                p.used.add(i)
                p.decisions.append({"decision": "same body", "detection": i, "object": n, "distance": round(dist, 3),
                                    "note": "another point on a body already matched"})
                continue
        lost = next((n for n in p.order if n in objs and objs[n].position is None and n not in p.held
                     and n not in p.shut_in and n not in matched and objs[n].type == d.type), None)
        if lost is not None:
            matched[lost] = i
            p.used.add(i)
            p.decisions.append({"decision": "re-acquired", "detection": i, "object": lost,
                                "note": "its position had been given up"})
            continue
        if d.partial:
            p.decisions.append({"decision": "ignored", "detection": i,
                                "note": "cut by the image edge in every view: not taken for a new object"})
            continue
        views = len({s.camera for s in d.sightings}) or 1
        existence = p.existence.founding(getattr(d, "score", None), views)
        goal_name = None
        if existence >= p.known:  # a tentative object gets the goal's name only once known (see ``confirm_names``)
            goal_name = next((n for n, t in sorted(named.items()) if n not in objs and t == d.type), None)
        name = goal_name or agent_name(d.type, taken)
        taken.add(name)
        frames = {f.name: f for f in cameras}
        objs[name] = BeliefObject(name, d.type, d.description, d.position, step, d.extent, 1, 0, False,
                                  existence=existence, confirmed=existence >= p.known,
                                  seen_view=_view_key([frames[c] for c in sorted({s.camera for s in d.sightings})
                                                       if c in frames]))
        p.order.append(name)
        p.new.append(name)
        matched[name] = i
        p.used.add(i)
        note = "the goal's name for it" if goal_name else "a name of the agent's own"
        if existence < p.known:
            note += f"; tentative: exists with P={probability(existence):.3f}"
        p.decisions.append({"decision": "new", "detection": i, "object": name, "note": note})


def _refine_matched(p: _Pass, detections: Sequence[Detection], cameras=()) -> None:
    """Each object matched again takes the detection's position (an immovable's running mean) and
    extent; a sighting from a view not counted before is evidence that it exists."""
    frames = {f.name: f for f in cameras}
    for name, i in p.matched.items():
        o, d = p.objs[name], detections[i]
        if name in p.new:
            continue
        if not math.isinf(o.existence):
            view = _view_key([frames[c] for c in sorted({s.camera for s in d.sightings}) if c in frames])
            if not view or view not in _views(o.seen_view):
                # A view seen before, even with others between, shows the same images again: the
                # same (sticky) point, no new evidence. Every view that counted is kept.
                hit = p.existence.hit_at(type_distance(o.position, d.position, o.type), GATE["movable"]) \
                    if o.position is not None else p.existence.hit
                o = replace(o, existence=o.existence + hit, seen_view=_add_view(o.seen_view, view))
                if o.existence >= p.known:
                    o = replace(o, confirmed=True)
        if o.predicted and not p.existence.certain:
            view = _view_key([frames[c] for c in sorted({s.camera for s in d.sightings}) if c in frames])
            c = o.candidate
            if not c or not view or c[3] == view or type_distance(c[:3], d.position, o.type) > MERGE_RADIUS.get(o.type, 0.06):
                # Where the agent put it, a false point inside the wide gate would take its name:
                # the first sighting waits for a second, distinct view that agrees (as near as
                # the detector's two views of one object are: two boxes side by side do not).
                p.objs[name] = replace(o, candidate=(*d.position, view))
                p.decisions.append({"decision": "candidate place", "detection": i, "object": name,
                                    "note": "seen near where it was put; its place is taken once another view agrees"})
                continue
            o = replace(o, candidate=())
        pos = d.position
        if _kind(o.type) == "immovable" and o.type != "drawer" and o.position is not None and not o.predicted:
            # It does not move: every point on it refines one estimate (a running mean). Where
            # points may be false, one farther than two views of one body merge is evidence that
            # it is there, but not where: it may be another body's, and would drag the estimate off.
            # "Far": beyond a small object's gate (the precision ``hit_at`` weighs sightings by too).
            n = max(1, o.sightings)
            far = not p.existence.certain and type_distance(o.position, d.position, o.type) > GATE["movable"]
            pos = o.position if far else tuple(round((a * n + b) / (n + 1), 3) for a, b in zip(o.position, d.position))
        p.objs[name] = replace(o, position=pos, extent=d.extent if d.extent is not None else o.extent,
                               sightings=o.sightings + 1, misses=0, predicted=False)


def _count_misses(p: _Pass, cameras, named: Mapping[str, str]) -> list[str]:
    """Count a miss for each positioned object a camera should see but did not; drop or unplace the
    ones missed too often. Returns the objects dropped as false detections."""
    objs = p.objs
    dropped: list[str] = []
    for name in list(p.order):
        o = objs.get(name)
        if o is None or name in p.matched or name in p.held or name in p.shut_in or o.position is None or o.predicted:
            continue  # a predicted position is the agent's guess, not a sighting to miss
        looking = [f for f in cameras if expected_in_view(f, o.position)]
        if not looking:
            continue
        view = _view_key(looking)
        if view == o.missed_view or (not p.existence.certain and view in _views(o.missed_view)):
            continue  # the same view again: its images cannot miss the object a second time independently
        shown = [f for f in looking if shows_whole(f, o.position, o.extent) and not _pointed_at(p, f, o)]
        if not shown and not p.existence.certain:
            continue  # cut by the edge, too small, or pointed at and rejected: not seeing it says nothing
        against = p.existence.against if shown else 0.0
        o = replace(o, misses=o.misses + 1, existence=o.existence + against,
                    missed_view=view if p.existence.certain else _add_view(o.missed_view, view))
        objs[name] = o
        p.decisions.append({"decision": "missed", "object": name, "misses": o.misses,
                            "note": "not re-seen where a camera should see it"
                            + ("" if math.isinf(o.existence) else f"; exists with P={probability(o.existence):.3f}")})
        why = None
        if p.existence.certain and o.sightings <= 1 and o.misses >= MISS_LIMIT and name not in named:
            # (with an existence model, its evidence decides: a point seen by both cameras at once
            # is not "seen once")
            why = f"seen once, then missed {o.misses} times: a false detection"
        elif o.existence <= -p.known and name not in p.held:
            why = (f"a phantom: existence P={probability(o.existence):.3f} at or below the floor "
                   f"{probability(-p.known):.3f} after {o.sightings} sighting(s) and {o.misses} miss(es) "
                   "where a camera should see it")
        if why is not None:
            del objs[name]
            dropped.append(name)
            p.why_dropped[name] = why
            p.decisions.append({"decision": "dropped", "object": name, "note": why})
        elif o.confirmed and o.existence < p.existence.founding() and name not in named:
            # Known once, now no better known than a first detection (misses from distinct views
            # since): tentative again, out of the planner's task until a view shows it (the band
            # between this and the confidence keeps an object from flickering in and out of the plan).
            objs[name] = replace(o, confirmed=False)
            p.decisions.append({"decision": "doubted", "object": name,
                                "note": f"exists with P={probability(o.existence):.3f} after {o.misses} miss(es): "
                                        "no longer known to exist"})
        elif _kind(o.type) == "movable" and o.misses > MISS_LIMIT and o.confirmed:
            objs[name] = replace(o, position=None, predicted=False)
            p.decisions.append({"decision": "position given up", "object": name,
                                "note": f"missed {o.misses} times where it should be visible"})
    return dropped


def goal_constants(goal, types: Mapping[str, str]) -> dict[str, str]:
    """The objects a goal names (constants, not variables), with their types from ``types``."""
    out = {}
    for n in subformulas(goal):
        if isinstance(n, Atom):
            for a in n.args:
                if not a.startswith("?") and a != ROBOT and a in types:
                    out[a] = types[a]
    return out


__all__ = ["GATE", "HAND_RADIUS", "MISS_LIMIT", "associate_unnamed", "confirm_names", "expected_in_view", "goal_constants"]


def referents(objects, facts, known) -> dict:
    """What the agent declares to the environment about each object (``bklva.envs.names.Referent``)."""
    holding = {a.args[1] for a in facts if a.pred == "holding"}
    support = {a.args[0]: a.args[1] for a in known if a.pred in ("on", "inside")}
    return {o.name: Referent(o.type, o.position, o.name in holding, support.get(o.name) if o.predicted else None)
            for o in objects}


def note_perception(detections: Sequence[Detection], assoc, last: Mapping) -> dict:
    """The step record's view of detection and association: points, masks, rejections, decisions."""
    dets = []
    for i, d in enumerate(detections):
        if d.name:
            continue
        dets.append({"index": i, "type": d.type, "description": d.description, "position": d.position,
                     "extent": d.extent, "object": dict(assoc.alias).get(f"#{i}"),
                     "sightings": [{"camera": s.camera, "u": s.u, "v": s.v, "label": s.label, "box": list(s.box),
                                    "rle": list(s.rle)} for s in d.sightings]})
    return {"detections": dets, "decisions": list(assoc.decisions), "dropped": list(assoc.dropped),
            "rejected": list(last.get("rejected", ()))[:50], "errors": list(last.get("errors", ()))[:20],
            "calls": last.get("calls", 0)}


def confirm_names(assoc: Association, was_tentative: frozenset[str],
                  named: Mapping[str, str]) -> tuple[Association, dict[str, str]]:
    """Give the goal's name to an object just known to exist that carries the agent's own name.

    A tentative object is founded under the agent's name (``cup3``), so that a phantom never
    takes the name the goal speaks of; once its existence is known (``known``), the first of
    the goal's names for its type that no object holds becomes its name (``BeliefObject.confirmed``). Returns the
    association renamed and the renames (old -> new)."""
    held = {o.name for o in assoc.objects}
    renames: dict[str, str] = {}
    for o in assoc.objects:
        if o.name in named or not o.confirmed or (o.name not in was_tentative and o.name not in assoc.new):
            continue
        goal_name = next((n for n, t in sorted(named.items()) if n not in held and t == o.type), None)
        if goal_name is not None:
            renames[o.name] = goal_name
            held.add(goal_name)
    if not renames:
        return assoc, renames

    def r(n: str) -> str:
        return renames.get(n, n)

    objects = tuple(replace(o, name=r(o.name)) for o in assoc.objects)
    decisions = tuple(assoc.decisions) + tuple(
        {"decision": "renamed", "object": new, "note": f"{old} is known to exist: the goal's name for it"}
        for old, new in renames.items())
    return replace(assoc, objects=objects, alias=MappingProxyType({k: r(v) for k, v in assoc.alias.items()}),
                   new=tuple(r(n) for n in assoc.new), visible=tuple(sorted(r(n) for n in assoc.visible)),
                   decisions=decisions), renames
