"""Property-based fuzzing of the contingent PDDL reader, LW1's dialect and hidden-world files.

For every generated input the reader gives a result or one `BklvaError` (one clear line on the
CLI), never another exception and never a hang (`no_hang`). Inputs are the small files of
tests/data/ mutated (tokens replaced by others of the dialect, parts deleted or duplicated,
text cut), and random s-expressions built from the dialects' keywords. The "ci" profile of
tests/conftest.py keeps the number of examples small and seeded; `--hypothesis-profile=long`
runs more.
"""

from __future__ import annotations

from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from bklva.errors import BklvaError
from bklva.pddl.reader import parse_domain, parse_hidden, parse_problem
from fuzz import no_hang

DATA = Path(__file__).parent / "data" / "lw1"
CORRIDOR = DATA / "layout" / "corridor"
LINE = DATA / "line"
SOURCES = {
    "line": (LINE / "d.pddl", LINE / "p.pddl", LINE / "h.pddl"),
    "coins": (DATA / "coins" / "d.pddl", DATA / "coins" / "p.pddl", DATA / "coins" / "hidden.pddl"),
    "lock": (DATA / "lock" / "d.pddl", DATA / "lock" / "p.pddl", DATA / "lock" / "hidden.pddl"),
    "corridor": (CORRIDOR / "d.pddl", CORRIDOR / "p4" / "p.pddl", CORRIDOR / "p4" / "h.pddl"),
}
TEXTS = {k: tuple(p.read_text() for p in v) for k, v in SOURCES.items()}

CLG_DOMAIN = """(define (domain d)
  (:requirements :strips :typing)
  (:types room item - object)
  (:constants hall - room)
  (:predicates (at ?r - room) (open ?r - room) (adj ?a ?b - room))
  (:action go :parameters (?a ?b - room)
    :precondition (and (at ?a) (adj ?a ?b) (open ?b))
    :effect (and (not (at ?a)) (at ?b) (forall (?x - room) (when (open ?x) (open ?x)))))
  (:action peek :parameters (?a ?b - room)
    :precondition (and (at ?a) (adj ?a ?b))
    :observe (open ?b)))
"""
CLG_PROBLEM = """(define (problem p) (:domain d)
  (:objects r1 r2 r3 - room)
  (:init (at r1) (adj r1 r2) (adj r2 r3) (adj r1 r3)
         (unknown (open r2)) (oneof (open r2) (open r3)) (or (open r2) (not (open r3))))
  (:goal (and (at r3) (not (at r1))))
  (:hidden (open r3)))
"""

WORDS = ("(", ")", "(", ")", "define", "domain", "problem", ":types", ":predicates", ":action", ":parameters",
         ":precondition", ":effect", ":observe", ":init", ":goal", ":objects", ":constants", ":hidden", "and", "or",
         "not", "forall", "exists", "when", "imply", "oneof", "unknown", "=", "-", "object", "?x", "?y", "?a", "r1",
         ":variable", ":obs-variable", ":sensing", ":sensing-model", "model-for", ":default-sensing", ":var-group",
         "such-that", ":requirements", ":strips", ":typing", "cell", "coin", "c1", "k1", "at", "open", ";", "\n", "")


def _mutate(text: str, data) -> str:
    """``text`` with a few edits: a token replaced by a word of the dialects, a span deleted,
    duplicated or moved, or the text cut short."""
    for _ in range(data.draw(st.integers(1, 4), label="edits")):
        if not text:
            break
        i = data.draw(st.integers(0, len(text) - 1), label="at")
        j = data.draw(st.integers(i, min(len(text), i + 40)), label="to")
        kind = data.draw(st.sampled_from(("replace", "delete", "duplicate", "cut", "insert")), label="edit")
        word = data.draw(st.sampled_from(WORDS), label="word")
        if kind == "replace":
            text = text[:i] + word + text[j:]
        elif kind == "delete":
            text = text[:i] + text[j:]
        elif kind == "duplicate":
            text = text[:j] + text[i:j] + text[j:]
        elif kind == "cut":
            text = text[:i]
        else:
            text = text[:i] + " " + word + " " + text[i:]
    return text


def _sexpr(depth: int = 3):
    atom = st.sampled_from([w for w in WORDS if w not in ("(", ")", ";", "\n", "")])
    if depth == 0:
        return atom
    return st.one_of(atom, st.lists(st.deferred(lambda: _sexpr(depth - 1)), max_size=5)
                     .map(lambda xs: "(" + " ".join(xs) + ")"))


def _read_all(domain_text: str, problem_text: str | None, hidden_text: str | None) -> None:
    """Read what can be read; any error must be a BklvaError."""
    with no_hang():
        try:
            domain = parse_domain(domain_text, "d.pddl")
        except BklvaError:
            return
        if problem_text is None:
            return
        try:
            problem, _ = parse_problem(problem_text, domain, "p.pddl")
        except BklvaError:
            return
        if hidden_text is None:
            return
        try:
            parse_hidden(hidden_text, domain, problem, "h.pddl")
        except BklvaError:
            return


@given(st.data())
def test_contingent_reader_gives_a_result_or_one_error(data):
    which = data.draw(st.sampled_from(("domain", "problem")), label="mutated")
    d = _mutate(CLG_DOMAIN, data) if which == "domain" else CLG_DOMAIN
    p = _mutate(CLG_PROBLEM, data) if which == "problem" else CLG_PROBLEM
    _read_all(d, p, None)


@given(st.data())
def test_lw1_reader_gives_a_result_or_one_error(data):
    name = data.draw(st.sampled_from(sorted(TEXTS)), label="files")
    d, p, h = TEXTS[name]
    which = data.draw(st.sampled_from(("domain", "problem")), label="mutated")
    _read_all(_mutate(d, data) if which == "domain" else d, _mutate(p, data) if which == "problem" else p, None)


@given(st.data())
def test_hidden_world_files_give_a_result_or_one_error(data):
    name = data.draw(st.sampled_from(sorted(TEXTS)), label="files")
    d, p, h = TEXTS[name]
    hidden = data.draw(st.one_of(st.builds(lambda: h).map(lambda t: _mutate(t, data)),
                                 _sexpr().map(lambda x: x), st.text(max_size=200)), label="hidden file")
    _read_all(d, p, hidden)


@given(_sexpr(4), st.sampled_from(("domain", "problem", "hidden")))
def test_random_sexpressions_give_a_result_or_one_error(text, where):
    if where == "domain":
        _read_all(text, None, None)
    elif where == "problem":
        _read_all(TEXTS["corridor"][0], text, None)
    else:
        _read_all(TEXTS["corridor"][0], TEXTS["corridor"][1], text)


@given(st.integers(1, 3000), st.sampled_from(("domain", "problem", "hidden", "formula")))
def test_deep_nesting_is_one_error_not_a_crash(depth, where):
    nested = "(and " * depth + "(robot-at c1)" + ")" * depth
    d, p, _ = TEXTS["corridor"]
    if where == "domain":
        _read_all(d.replace("(robot-at ?a) (treasure-at ?a))", nested.replace("c1", "?a") + ")", 1), None, None)
    elif where == "problem":
        _read_all(d, p.replace("(:goal (have-treasure))", f"(:goal {nested})"), None)
    elif where == "hidden":
        _read_all(d, p, "(define (problem x) (:hidden " + "(and " * depth + "(robot-at c1)" + ")" * depth + "))")
    else:
        _read_all(d, p.replace("(robot-at c1)", "(robot-at c1) " + "(and " * depth + "(adj c1 c2)" + ")" * depth, 1),
                  None)


def _conditions(depth: int):
    leaf = st.builds(lambda i, pos: ("lit", i, pos), st.integers(0, 5), st.booleans())
    return st.recursive(leaf, lambda inner: st.tuples(st.sampled_from(["and", "or"]), st.lists(inner, min_size=2,
                                                                                               max_size=3)),
                        max_leaves=depth)


@given(_conditions(12))
def test_prime_definition_of_a_sensed_condition_is_the_condition(shape):
    """The clauses that define a sensed condition's atom (its prime clauses over the atoms it
    reads) hold in exactly the assignments where the atom equals the condition."""
    from bklva.pddl import lw1
    from bklva.pddl.model import Atom, Literal

    xs = [Atom("x", (str(i),)) for i in range(6)]

    def value(node):
        if node[0] == "lit":
            return Literal(xs[node[1]], node[2])
        return lw1._join(node[0], [value(x) for x in node[1]])

    v = value(shape)
    if isinstance(v, (bool, Literal)):
        return  # a literal is defined by two clauses of its own, not by prime clauses
    h = Atom("h")
    with no_hang():
        clauses = lw1._prime_definition(Literal(h), v, None)
    assert clauses is not None  # six atoms: never past the limits
    for bits in range(1 << 7):
        world = {x for i, x in enumerate(xs) if bits >> i & 1} | ({h} if bits >> 6 & 1 else set())
        holds = all(any((l.atom in world) == l.positive for l in c.literals) for c in clauses)
        assert holds == ((h in world) == lw1._evaluate(v, world))
