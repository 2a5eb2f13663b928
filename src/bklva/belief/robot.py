"""The robot's belief and its update rules: objects, evidence per atom, and what it knows.

The belief holds the objects believed to exist (type, description, position where
known), the robot's own state and the properties types give as plain facts, and a
log-odds value per atom the perceiver was asked about (``bklva.belief.evidence``).
From these it derives the three values the planner sees: known true, known false,
unknown.

Every rule that changes the belief is a function here, each a stage of one update:

* ``associate`` - detections join known objects (by name, or by type, description and
  position) or become new objects; an object a model detector found exists with a
  probability of its own (``bklva.belief.objects.ExistenceModel``): until that passes the
  confidence threshold it is *tentative* (``RobotBelief.tentative``), held and looked for but
  outside every task the planner sees (``RobotBelief.types``), and no question is asked of it;
* ``take_self_state`` - the robot's own state comes whole from each observation;
* ``fuse_answers`` - each answer adds its log-odds to the atom's value (answers since the
  last modelled change of the atom); an answer that disagrees with the value held is
  recorded as a contradiction, whether it overturns it or not;
* ``one_place`` - a movable stands on, or lies inside, one thing at a time: among several
  places known true the best supported stays, the others become known false;
* ``unseen_contents`` - a drawer known not to be empty in which nothing was ever seen
  still hides what it holds: its emptiness counts as unknown;
* ``progress`` - an action's modelled effects, as the K-translation models them: a changed
  atom's evidence is reset to the effect's value, an atom made uncertain to zero.

Known values do not revert to unknown by observation alone, except where answers really
disagree: evidence against a value can bring its posterior below the threshold, and then
the planner looks again.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from types import MappingProxyType

from bklva.belief.association import associate_unnamed
from bklva.belief.evidence import (
    EFFECT_LOG_ODDS,
    answer_probability,
    fuse,
    fuse_view,
    logit,
    probability,
    threshold,
)
from bklva.belief.objects import CERTAIN, Association, BeliefObject, ExistenceModel
from bklva.belief.state import LiteralBelief, knows_k
from bklva.errors import PerceptionError
from bklva.pddl.ground import GroundAction, atoms_of, simplify
from bklva.pddl.model import Atom, Formula
from bklva.perception.base import Answer, Detection
from bklva.tasks.predicates import kind_of
from bklva.tasks.world import ROBOT

ASSOCIATION_RADIUS = 0.15  # metres: a detection this close to a known object of the same kind is that object
LOCATION = ("on", "inside")  # a movable stands on, or lies inside, one thing at a time


@dataclass(frozen=True)
class RobotBelief:
    """What the agent believes; immutable, every update returns a new one.

    ``facts``: the robot's own state and the type-given properties (certain).
    ``log_odds``: evidence per atom, since an action last changed it.
    What it *knows* is a query with the agent's policy, the confidence threshold:
    ``at(confidence)`` (``Knowing``) - the facts, and the atoms whose posterior passes the
    threshold either way, less what a place rule withholds. The belief itself holds no
    threshold.
    """

    objects: tuple[BeliefObject, ...] = ()
    facts: frozenset[Atom] = frozenset()
    log_odds: Mapping[Atom, float] = field(default_factory=dict)
    holders: frozenset[str] = frozenset()  # drawers some object has been believed to lie in
    withheld: frozenset[Atom] = frozenset()  # atoms a place rule keeps unknown whatever the evidence
    # Per drawer: answers on its emptiness while the rule withheld it (bounds the looks; see
    # ``unseen_contents``).
    looked_unseen: Mapping[str, int] = field(default_factory=dict)
    # Objects not yet known to exist at the agent's confidence (``tentative_at``): held, not planned with.
    tentative: frozenset[str] = frozenset()
    # Per atom, what each view (``Answer.view``) has said of it since the atom last changed
    # (``bklva.belief.evidence.fuse_view``): answers are fused per view, not per answer.
    views: Mapping[Atom, Mapping[str, tuple]] = field(default_factory=dict)
    # Atoms a look looked at again and learnt nothing of (the same image again), with the view it
    # saw: their looks are not planned while the robot's views stay that one (``update_beliefs``).
    spent: Mapping[Atom, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "log_odds", MappingProxyType(dict(self.log_odds)))

    def at(self, confidence: float) -> Knowing:
        """What the belief knows at ``confidence`` (P an atom needs, either way, to count as known)."""
        cache = self.__dict__.setdefault("_knowing", {})
        k = cache.get(confidence)
        if k is None:
            k = cache[confidence] = Knowing(self, confidence)
        return k

    def object(self, name: str) -> BeliefObject | None:
        for o in self.objects:
            if o.name == name:
                return o
        return None

    @property
    def types(self) -> dict[str, str]:
        """Name -> type of the objects known to exist (tentative ones left out), and the robot."""
        out = {o.name: o.type for o in self.objects if o.name not in self.tentative}
        out[ROBOT] = "robot"
        return out

    def existence(self, name: str) -> float | None:
        """P(the object ``name`` exists), None for a name the belief does not hold."""
        o = self.object(name)
        return None if o is None else probability(o.existence)

    def probability(self, atom: Atom) -> float | None:
        """P(atom) from the evidence, 1/0 for facts, None when nothing is known of it."""
        if atom in self.facts:
            return 1.0
        if kind_of(atom.pred) in ("robot", "property"):
            return 0.0
        l = self.log_odds.get(atom)
        return None if l is None else probability(l)

    def lean(self, atom: Atom) -> bool | None:
        """Which way the evidence points, known or not (None: no evidence, or even)."""
        l = self.log_odds.get(atom, 0.0)
        return True if l > 0 else False if l < 0 else None


@dataclass(frozen=True, eq=False)
class Knowing:
    """What ``belief`` knows at the threshold ``confidence``: the answer of ``RobotBelief.at``."""

    belief: RobotBelief
    confidence: float

    @cached_property
    def _known(self) -> tuple[frozenset[Atom], frozenset[Atom]]:
        t = threshold(self.confidence)
        kt = set(self.belief.facts)
        kf = set()
        withheld = self.belief.withheld
        for a, l in self.belief.log_odds.items():
            if a in withheld:
                continue
            if l >= t:
                kt.add(a)
            elif l <= -t:
                kf.add(a)
        return frozenset(kt), frozenset(kf)

    @property
    def known_true(self) -> frozenset[Atom]:
        return self._known[0]

    @property
    def known_false(self) -> frozenset[Atom]:
        return self._known[1]

    @property
    def objects(self) -> tuple[BeliefObject, ...]:
        return self.belief.objects

    @property
    def facts(self) -> frozenset[Atom]:
        return self.belief.facts

    @property
    def types(self) -> dict[str, str]:
        return self.belief.types

    def value(self, atom: Atom) -> bool | None:
        kt, kf = self._known
        if atom in kt:
            return True
        if atom in kf:
            return False
        if kind_of(atom.pred) in ("robot", "property"):
            return False  # the robot knows its own state and the properties types give
        return None

    def knows(self, formula: Formula) -> bool:
        f = simplify(formula)
        # The closed world of robot state and properties, made explicit for the atoms f reads.
        kt, kf = self._known
        closed = {a for a in atoms_of(f) if a not in kf and self.value(a) is False}
        return knows_k(f, kt, kf | closed)


# -- the update stages -----------------------------------------------------------------


def associate(objects: Sequence[BeliefObject], detections: Iterable[Detection], step: int,
              radius: float = ASSOCIATION_RADIUS, *, belief: Knowing | None = None, cameras=(),
              named: Mapping[str, str] | None = None, existence: ExistenceModel = CERTAIN,
              pointed: Sequence[Mapping] = ()) -> Association:
    """Match detections to believed objects (by name, else type, description and a radius); the rest are new.

    Detections without names (a model's) go through ``bklva.belief.association``: gated
    3D matching, objects held or shut in a drawer not expected, misses counted, new objects
    named by the agent; ``belief`` (what is known after the action's effects: ``RobotBelief.at``),
    the step's ``cameras`` and the goal's ``named`` objects (name -> type) inform it, and
    ``existence`` weighs its detections as evidence that the objects exist (judged at the
    confidence of ``belief``; ``pointed``: the points the detector rejected). Named detections (the simulator's masks) are certain objects.
    """
    detections = list(detections)
    if any(not d.name for d in detections) or (belief is not None and named is not None):
        known = threshold(belief.confidence) if belief is not None else math.inf
        return associate_unnamed(objects, [d for d in detections if not d.name], step, belief=belief,
                                 cameras=cameras, named=named or {}, existence=existence, known=known,
                                 pointed=pointed)
    objects = list(objects)
    index = {o.name: i for i, o in enumerate(objects)}
    alias: dict[str, str] = {}
    new: list[str] = []
    for d in detections:
        match = d.name if d.name in index else _nearest(d, objects, radius)
        if match is not None:
            alias[d.name] = match
            if d.position is not None:
                i = index[match]
                o = objects[i]
                objects[i] = BeliefObject(o.name, o.type, o.description, d.position, o.discovered_at)
            continue
        index[d.name] = len(objects)
        objects.append(BeliefObject(d.name, d.type, d.description, d.position, step))
        alias[d.name] = d.name
        new.append(d.name)
    visible = tuple(sorted(set(alias.values())))
    return Association(tuple(objects), MappingProxyType(alias), tuple(new), visible)


def _nearest(d: Detection, objects: Sequence[BeliefObject], radius: float) -> str | None:
    """A known object of the same type and description near the detection, if any."""
    if d.position is None:
        return None
    best = None
    for o in objects:
        if o.type != d.type or o.description != d.description or o.position is None:
            continue
        dist = math.dist(o.position, d.position)
        if dist <= radius and (best is None or dist < best[0]):
            best = (dist, o.name)
    return None if best is None else best[1]


def rename(atom: Atom, alias: Mapping[str, str]) -> Atom:
    return Atom(atom.pred, tuple(alias.get(a, a) for a in atom.args))


def take_self_state(facts: frozenset[Atom], observed: Iterable[Atom], alias: Mapping[str, str],
                    properties: Iterable[Atom] = ()) -> frozenset[Atom]:
    """The robot's own state comes whole from the observation; properties of new objects are added."""
    kept = {a for a in facts if kind_of(a.pred) != "robot"}
    return frozenset(kept | {rename(a, alias) for a in observed} | set(properties))


def answer_log_odds(answer: Answer, assumed_wrong: float) -> float:
    """How far one answer moves its atom: from the answer's own probability, clipped to what the
    assumed error rate allows, or from the assumed error rate alone."""
    q = assumed_wrong
    if answer.p_true is not None:
        p = answer.p_true
        if not isinstance(p, (int, float)) or isinstance(p, bool) or math.isnan(p) or not 0.0 <= p <= 1.0:
            raise PerceptionError(f"the perceiver gave the probability {p!r} for {answer.atom}; "
                                  "a probability must be a number in [0, 1]")
        if q > 0:
            p = min(max(p, q), 1.0 - q)
        return logit(p)
    return logit(answer_probability(bool(answer.value), q))


@dataclass(frozen=True)
class Fused:
    log_odds: Mapping[Atom, float]
    changed: tuple[Atom, ...]  # atoms whose evidence moved, in the order first moved
    contradictions: tuple[str, ...]
    views: Mapping[Atom, Mapping[str, tuple]] = field(default_factory=dict)
    repeated: frozenset[Atom] = frozenset()  # atoms answered from a view already fused: no new evidence


def fuse_answers(log_odds: Mapping[Atom, float], answers: Iterable[Answer], *, assumed_wrong: float,
                 confidence: float, sticky: float = 0.0, views: Mapping[Atom, Mapping[str, tuple]] | None = None) -> Fused:
    """Add each answer's evidence, per view where the assumed stickiness is above 0
    (``bklva.belief.evidence``); say where an answer disagreed with a known value."""
    t = threshold(confidence)
    out = dict(log_odds)
    seen = {a: dict(v) for a, v in (views or {}).items()}
    repeated: set[Atom] = set()
    changed: list[Atom] = []
    notes: list[str] = []
    for ans in answers:
        if ans.value is None:
            continue  # "cannot tell" is no evidence
        atom = ans.atom
        w = answer_log_odds(ans, assumed_wrong)
        if sticky and ans.view is not None and not math.isinf(w):
            per = seen.setdefault(atom, {})
            if ans.view in per:
                repeated.add(atom)
            per[ans.view], w = fuse_view(per.get(ans.view), bool(ans.value), w, ans.p_true is not None,
                                         assumed_wrong, sticky)
        old = out.get(atom, 0.0)
        new = fuse(old, w)
        out[atom] = new
        if atom not in changed:
            changed.append(atom)
        held = True if old >= t else False if old <= -t else None
        now = True if new >= t else False if new <= -t else None
        said = "true" if ans.value else "false"
        if held is not None and held != ans.value:
            if now == held:
                notes.append(f"{atom}: observed {said}, kept {str(held).lower()} (P={probability(new):.3f})")
            else:
                now_s = "unknown" if now is None else str(now).lower()
                notes.append(f"{atom}: was {str(held).lower()}, now {now_s} after an answer {said} "
                             f"(P={probability(new):.3f})")
    return Fused(MappingProxyType(out), tuple(changed), tuple(notes), MappingProxyType(seen), frozenset(repeated))


def one_place(log_odds: Mapping[Atom, float], confidence: float) -> tuple[dict[Atom, float], tuple[str, ...]]:
    """Keep one believed place per movable: the best-supported one; the others become known false.

    A place held with log-odds ``l`` bounds every other place of the same movable to ``-l``
    (the places exclude each other); the rule runs only where several places pass the
    threshold at once, which an exact perceiver never produces.
    """
    t = threshold(confidence)
    out = dict(log_odds)
    places: dict[str, list[Atom]] = {}
    for a, l in out.items():
        if a.pred in LOCATION and l >= t:
            places.setdefault(a.args[0], []).append(a)
    notes = []
    for m, atoms in sorted(places.items()):
        if len(atoms) < 2:
            continue
        keep = max(sorted(atoms), key=lambda a: out[a])
        for a in sorted(atoms):
            if a != keep:
                out[a] = min(out[a], -out[keep]) if not math.isinf(out[keep]) else -math.inf
                if out[a] > -t:  # equal support both ways: still known false, as the rule says
                    out[a] = -t
                notes.append(f"{a}: {m} is already believed at {keep}; set false")
    return out, tuple(notes)


UNSEEN_LOOKS = 3  # looks into a drawer believed non-empty, with nothing seen in it, before the rule yields


def unseen_contents(log_odds: Mapping[Atom, float], types: Mapping[str, str], holders: frozenset[str],
                    confidence: float, looked: Mapping[str, int] | None = None) -> tuple[frozenset[Atom], tuple[str, ...]]:
    """Drawers believed non-empty in which no object was ever seen: their emptiness is withheld
    (unknown), so the agent looks again instead of declaring a goal over objects never seen.

    At most ``UNSEEN_LOOKS`` times per drawer (``looked``: the answers so far while withheld):
    a detector that misses what lies in a drawer from where the robot looks misses it again
    from there, and an endless look is worse than a belief that names its gap."""
    t = threshold(confidence)
    looked = looked or {}
    out, notes = set(), []
    for a, l in sorted(log_odds.items()):
        if a.pred == "containerempty" and l <= -t and types.get(a.args[0]) == "drawer" and a.args[0] not in holders:
            if looked.get(a.args[0], 0) >= UNSEEN_LOOKS:
                notes.append(f"{a}: not empty, but nothing seen inside it after {UNSEEN_LOOKS} looks; "
                             "believed not empty, its content unseen")
                continue
            out.add(a)
            notes.append(f"{a}: not empty, but nothing seen inside it yet; looking again")
    return frozenset(out), tuple(notes)


def progress(belief: RobotBelief, action: GroundAction, confidence: float) -> RobotBelief:
    """The belief after ``action``'s modelled effects, over what it knows at ``confidence``: evidence
    on every atom it changed is replaced by the effect (``EFFECT_LOG_ODDS`` either way, or 0 where
    the effect leaves the atom uncertain)."""
    known = belief.at(confidence)
    kt, kf = known.known_true, known.known_false
    after = LiteralBelief((), kt, kf, ()).progress(action)
    changed = (kt ^ after.known_true) | (kf ^ after.known_false)
    facts = set(belief.facts)
    log_odds = dict(belief.log_odds)
    for a in changed:
        value = True if a in after.known_true else False if a in after.known_false else None
        if a in belief.facts or (value is True and kind_of(a.pred) in ("robot", "property")):
            # Plain facts follow the effect directly (the next observation confirms the robot's state).
            facts.discard(a)
            if value:
                facts.add(a)
            continue
        if kind_of(a.pred) in ("robot", "property"):
            continue  # made false: absent from the facts is false
        log_odds[a] = 0.0 if value is None else (EFFECT_LOG_ODDS if value else -EFFECT_LOG_ODDS)
    return RobotBelief(belief.objects, frozenset(facts), log_odds, belief.holders, belief.withheld - changed,
                       belief.looked_unseen, belief.tentative,
                       {a: v for a, v in belief.views.items() if a not in changed},
                       {a: v for a, v in belief.spent.items() if a not in changed})


def update_beliefs(belief: RobotBelief, association: Association, facts: frozenset[Atom],
                   answers: Sequence[Answer], *, assumed_wrong: float,
                   confidence: float, sticky: float = 0.0,
                   sensed: Atom | None = None, view: str | None = None) -> tuple[RobotBelief, Fused, tuple[str, ...]]:
    """Fold one observation's answers into the belief and apply the place rules (whose "believed"
    is "known at ``confidence``"). ``sensed``: the atom the step's look looked at; where its
    answers came only from views already fused and moved nothing, it is ``spent`` at ``view``
    (the observation's, ``bklva.observation.views_of``) until the views change.

    Returns the new belief, the fusion (changed atoms, contradictions) and the place rules' notes.
    """
    fused = fuse_answers(belief.log_odds, answers, assumed_wrong=assumed_wrong, confidence=confidence, sticky=sticky,
                         views=belief.views)
    log_odds, notes = one_place(fused.log_odds, confidence)
    t = threshold(confidence)
    holders = set(belief.holders) | {a.args[1] for a, l in log_odds.items() if a.pred == "inside" and l >= t}
    holders |= {a.args[1] for a in facts if a.pred == "inside"}
    types = {o.name: o.type for o in association.objects}
    looked = dict(belief.looked_unseen)
    for ans in answers:
        if ans.value is not None and ans.atom in belief.withheld:
            looked[ans.atom.args[0]] = looked.get(ans.atom.args[0], 0) + 1
    withheld, notes2 = unseen_contents(log_odds, types, frozenset(holders), confidence, looked)
    spent = {a: v for a, v in belief.spent.items() if v == view}
    if sensed is not None and sensed in fused.repeated and fused.log_odds.get(sensed) == belief.log_odds.get(sensed):
        spent[sensed] = view
        notes2 += (f"{sensed}: looked at again from an image already used; no new evidence from here",)
    new = RobotBelief(association.objects, facts, log_odds, frozenset(holders), withheld, looked,
                      tentative_at(association.objects, confidence), fused.views, spent)
    return new, fused, notes + notes2


def tentative_at(objects: Iterable[BeliefObject], confidence: float) -> frozenset[str]:
    """The objects whose existence has not been known at ``confidence`` (P below it so far)."""
    t = threshold(confidence)
    return frozenset(o.name for o in objects if not o.confirmed and o.existence < t)
