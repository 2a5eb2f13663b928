"""Reading contingent PDDL: every bundled file, and one clear error per kind of bad input."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from bklva.errors import BeliefError, BklvaError, PDDLSemanticError, PDDLSyntaxError, UnsupportedFeatureError
from bklva.evaluation.contingent import check_hidden_worlds
from bklva.pddl.ground import ground
from bklva.pddl.model import Atom
from bklva.pddl.reader import load_task, parse_domain, parse_problem
from conftest import clg_instances, hidden_file, instance_id, needs_clg, write

DOMAIN = """
(define (domain d)
  (:requirements :strips :typing)
  (:types room)
  (:predicates (at ?r - room) (open ?r - room) (adj ?a ?b - room))
  (:action go :parameters (?a ?b - room)
    :precondition (and (at ?a) (adj ?a ?b) (open ?b))
    :effect (and (not (at ?a)) (at ?b)))
  (:action peek :parameters (?a ?b - room)
    :precondition (and (at ?a) (adj ?a ?b))
    :observe (open ?b)))
"""

PROBLEM = """
(define (problem p) (:domain d)
  (:objects r1 r2 r3 - room)
  (:init (at r1) (adj r1 r2) (adj r2 r3) (adj r1 r3)
         (unknown (open r2)) (oneof (open r2) (open r3)))
  (:goal (at r3)))
"""


@needs_clg
@pytest.mark.parametrize("inst", clg_instances(), ids=instance_id)
def test_reads_every_clg_instance(inst):
    task, _ = load_task(inst / "d.pddl", inst / "p.pddl", hidden_file(inst))
    assert task.domain.actions
    assert task.problem.uncertain_atoms(), "every CLG problem has something unknown"
    assert any(a.is_sensing for a in task.domain.actions)
    # The hidden worlds (from hidden.pddl or inside the problem) agree with the initial belief.
    check_hidden_worlds(task, ground(task))


@needs_clg
def test_constants_after_predicates_and_actions_without_parameters():
    inst = next(p for p in clg_instances() if p.name == "localize3")
    task, _ = load_task(inst / "d.pddl", inst / "p.pddl")
    assert "p1-1" in task.objects
    sense = task.domain.action("sense-up")
    assert sense.params == () and sense.observe == Atom("free-up")
    assert len(task.problem.hidden) == 1  # the (:hidden ...) form written inside the problem


def test_reads_observe_unknown_oneof(tmp_path):
    task, warnings = load_task(write(tmp_path, "d.pddl", DOMAIN), write(tmp_path, "p.pddl", PROBLEM))
    assert warnings == []
    assert task.domain.action("peek").observe == Atom("open", ("?b",))
    assert task.problem.unknown == {Atom("open", ("r2",))}
    assert [c.kind for c in task.problem.clauses] == ["oneof"]
    assert task.problem.uncertain_atoms() == {Atom("open", ("r2",)), Atom("open", ("r3",))}


def test_names_are_case_insensitive(tmp_path):
    task, _ = load_task(write(tmp_path, "d.pddl", DOMAIN.upper()), write(tmp_path, "p.pddl", PROBLEM))
    assert task.domain.name == "d"


def _err(exc_type, text, *, domain=DOMAIN, tmp_path):
    d = write(tmp_path, "d.pddl", domain)
    p = write(tmp_path, "p.pddl", text)
    with pytest.raises(exc_type) as info:
        load_task(d, p)
    return info.value


def test_unbalanced_parenthesis_names_the_line(tmp_path):
    err = _err(PDDLSyntaxError, "(define (problem p) (:domain d)\n  (:init (at r1)\n", tmp_path=tmp_path)
    # The innermost form left open, (:init on line 2, is the one to point at.
    assert err.line == 2 and "never closed" in err.message
    assert str(err).startswith(str(tmp_path / "p.pddl") + ":2:")


def test_unknown_predicate_suggests_the_right_one(tmp_path):
    bad = PROBLEM.replace("(adj r2 r3)", "(adjj r2 r3)")
    err = _err(PDDLSemanticError, bad, tmp_path=tmp_path)
    assert "unknown predicate 'adjj'" in err.message and "did you mean 'adj'" in err.message
    assert err.line == 4


def test_unknown_object(tmp_path):
    err = _err(PDDLSemanticError, PROBLEM.replace("(goal (at r3))", "(goal (at r9))").replace("(:goal (at r3))", "(:goal (at r9))"), tmp_path=tmp_path)
    assert "unknown object 'r9'" in err.message


def test_wrong_arity(tmp_path):
    err = _err(PDDLSemanticError, PROBLEM.replace("(at r1)", "(at r1 r2)"), tmp_path=tmp_path)
    assert "takes 1 argument(s), found 2" in err.message


def test_unknown_type(tmp_path):
    err = _err(PDDLSemanticError, PROBLEM.replace("- room)", "- rooom)"), tmp_path=tmp_path)
    assert "unknown type 'rooom'" in err.message and "did you mean 'room'" in err.message


def test_unbound_variable_in_domain(tmp_path):
    bad = DOMAIN.replace("(open ?b))\n    :effect", "(open ?c))\n    :effect")
    with pytest.raises(PDDLSemanticError, match=r"variable \?c is not bound"):
        parse_domain(bad, "d.pddl")


@pytest.mark.parametrize(
    "change, message",
    [
        (("(:predicates", "(:functions (f))\n  (:predicates"), "':functions' is not supported"),
        (("(at ?b)))", "(at ?b) (increase (f) 1)))"), "numeric effect"),
        (("(?a ?b - room)\n    :precondition (and (at ?a) (adj ?a ?b))", "(?a - (either room) ?b - room)\n    :precondition (and (at ?a) (adj ?a ?b))"), "either"),
        (("(:requirements :strips :typing)", "(:requirements :strips :fluents)"), "requirement ':fluents'"),
    ],
)
def test_unsupported_features_are_rejected(change, message):
    with pytest.raises(UnsupportedFeatureError, match=message):
        parse_domain(DOMAIN.replace(*change), "d.pddl")


def test_sensing_with_effects_is_rejected():
    bad = DOMAIN.replace(":observe (open ?b)))", ":effect (at ?a) :observe (open ?b)))")
    with pytest.raises(UnsupportedFeatureError, match="both ':effect' and ':observe'"):
        parse_domain(bad, "d.pddl")


def test_fact_also_declared_unknown(tmp_path):
    err = _err(PDDLSemanticError, PROBLEM.replace("(at r1)", "(at r1) (open r2)"), tmp_path=tmp_path)
    assert "declared uncertain" in err.message


def test_hidden_world_contradicting_the_belief(tmp_path):
    d = write(tmp_path, "d.pddl", DOMAIN)
    p = write(tmp_path, "p.pddl", PROBLEM)
    h = write(tmp_path, "h.pddl", "(define (problem p)\n (:hidden (open r2))\n (:hidden (open r2) (open r3)))")
    task, _ = load_task(d, p, h)
    with pytest.raises(BeliefError) as info:
        check_hidden_worlds(task, ground(task))
    assert info.value.line == 3 and "oneof" in info.value.message
    h2 = write(tmp_path, "h2.pddl", "(define (problem p) (:hidden (open r3) (adj r3 r1)))")
    task, _ = load_task(d, p, h2)
    with pytest.raises(BeliefError, match=r"\(adj r3 r1\), which the initial belief knows to be false"):
        check_hidden_worlds(task, ground(task))


def test_domain_name_mismatch_is_a_warning_not_silence(tmp_path):
    domain = parse_domain(DOMAIN, "d.pddl")
    _, warnings = parse_problem(PROBLEM.replace("(:domain d)", "(:domain other)"), domain, "p.pddl")
    assert len(warnings) == 1 and "'other'" in warnings[0]


def test_a_type_cycle_is_refused_with_its_line(tmp_path):
    text = DOMAIN.replace("(:types room)", "(:types room item - thing\n           thing - item)")
    with pytest.raises(PDDLSemanticError, match=r"d.pddl:[45]: the type hierarchy has a cycle \((thing - item - thing|"
                                                r"item - thing - item)\)"):
        parse_domain(text, "d.pddl")
    with pytest.raises(PDDLSemanticError, match=r"cycle \(room - room\)"):
        parse_domain(DOMAIN.replace("(:types room)", "(:types room - room)"), "d.pddl")


@pytest.mark.parametrize("section,again", [
    (":init", "(:init (at r2) (adj r1 r2) (open r2))"),
    (":goal", "(:goal (at r2))"),
])
def test_a_second_init_or_goal_is_refused_not_silently_used(section, again):
    d = parse_domain(DOMAIN)
    text = PROBLEM.replace("  (:goal (at r3)))", f"  (:goal (at r3))\n  {again})")
    line = text.splitlines().index(f"  {again})") + 1
    with pytest.raises(PDDLSyntaxError, match=rf"p.pddl:{line}: a second '{section}' section \(the first is on line "
                                              r"\d+\); a problem has one"):
        parse_problem(text, d, "p.pddl")


@pytest.mark.parametrize("which", ["domain", "problem", "hidden"])
def test_a_named_pipe_is_refused_at_once_not_waited_on(tmp_path, which):
    """A FIFO with no writer would block an ordinary open for ever: the reader opens every PDDL
    file as bklva reads files (regular files only, without blocking) and says so in one line."""
    paths = {"domain": write(tmp_path, "d.pddl", DOMAIN), "problem": write(tmp_path, "p.pddl", PROBLEM),
             "hidden": write(tmp_path, "h.pddl", "(:hidden (at r1) (open r2))")}
    fifo = tmp_path / f"{which}.fifo"
    os.mkfifo(fifo)
    paths[which] = fifo
    # The limit only catches a hang (the refusal takes well under a second).
    r = subprocess.run([sys.executable, "-m", "bklva.cli", "contingent", str(paths["domain"]), str(paths["problem"]),
                        "--hidden", str(paths["hidden"])], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [f"bklva: error: {fifo}: is a named pipe, expected a PDDL file"]
    with pytest.raises(BklvaError, match="is a named pipe"):
        load_task(*(paths[k] for k in ("domain", "problem", "hidden")))


def test_every_pddl_read_goes_through_the_one_file_check(tmp_path, monkeypatch):
    """The reader opens files through bklva.outputs.read_text (a FIFO created after the type check
    is still refused there, without blocking)."""
    from bklva.pddl import reader

    seen = []
    real = reader.read_text
    monkeypatch.setattr(reader, "read_text", lambda p, what: seen.append(str(p)) or real(p, what))
    d, p = write(tmp_path, "d.pddl", DOMAIN), write(tmp_path, "p.pddl", PROBLEM)
    h = write(tmp_path, "h.pddl", "(:hidden (at r1) (open r2))")
    load_task(d, p, h)
    assert seen == [str(d), str(p), str(h)]
    fifo = tmp_path / "late.fifo"
    os.mkfifo(fifo)
    with pytest.raises(BklvaError, match="not a regular file"):
        real(fifo, "the PDDL file")
