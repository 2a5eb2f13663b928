"""The fault suite: bad input and hostile files for every command, as tables.

Each case runs ``bklva`` in-process in a sandbox folder (``fault_harness``) and checks
the exit status, that exactly one clear line explains it (with the file and line where
there is one), that no traceback escapes, and that no file changed outside the place the
command may write. Model-server faults are in test_faults_models.py, evaluation faults
(and kill-and-resume) in test_faults_eval.py.
"""

from __future__ import annotations

import json
import os
import sys

import pytest

from fault_harness import FETCH, Sandbox

DOMAIN = (FETCH / "domain.pddl").read_text()
PROBLEM = (FETCH / "problem.pddl").read_text()


@pytest.fixture
def box(tmp_path, capsys, monkeypatch):
    return Sandbox(tmp_path, capsys, monkeypatch)


def _edit(text: str, old: str, new: str) -> str:
    assert text.count(old) >= 1, old
    return text.replace(old, new, 1)


# (case id, file edited, old, new, what the message must say)
D, P = "domain", "problem"
PDDL_FAULTS = [
    ("missing-close", D, "(delivered ?i)))))", "(delivered ?i))))", "missing ')'"),
    ("extra-close", D, "(delivered ?i)))))", "(delivered ?i))))))", "unexpected ')'"),
    ("symbol-outside", D, "(define (domain fetch)", "hello (define (domain fetch)", "unexpected symbol 'hello'"),
    ("unknown-predicate", D, "(connected ?from ?to))", "(conected ?from ?to))", "unknown predicate 'conected'"),
    ("wrong-arity", D, "(and (at ?r) (not (light-on ?r)))", "(and (at ?r ?r) (not (light-on ?r)))", "takes 1 argument"),
    ("unknown-param-type", D, ":parameters (?r - room)\n    :precondition (and (at ?r) (not",
     ":parameters (?r - rom)\n    :precondition (and (at ?r) (not", "unknown type 'rom'"),
    ("unbound-variable", D, ":effect (light-on ?r))", ":effect (light-on ?q))", "variable ?q is not bound"),
    ("duplicate-action", D, "(:action pick", "(:action drop", "defined twice"),
    ("effect-and-observe", D, ":observe (light-on ?r))", ":observe (light-on ?r) :effect (light-on ?r))",
     "both ':effect' and ':observe'"),
    ("multi-atom-observe", D, ":observe (light-on ?r))", ":observe (light-on ?r) (at ?r))", "lists 2 atoms"),
    ("observe-equality", D, ":observe (light-on ?r))", ":observe (= ?r ?r))", "observing equality"),
    ("observe-formula", D, ":observe (light-on ?r))", ":observe (and (light-on ?r) (at ?r)))", "single atom"),
    ("either-type", D, ":parameters (?r - room)\n    :precondition (at ?r)",
     ":parameters (?r - (either room item))\n    :precondition (at ?r)", "'(either ...)' types are not supported"),
    ("numeric-effect", D, ":effect (light-on ?r))", ":effect (increase (total-cost) 1))", "numeric effect"),
    ("nondeterministic-effect", D, ":effect (light-on ?r))", ":effect (oneof (light-on ?r) (at ?r)))",
     "non-deterministic effect"),
    ("unknown-requirement", D, ":conditional-effects)", ":conditional-effects :fluents)", "':fluents' is not supported"),
    ("durative-action", D, "(:action move", "(:durative-action fly) (:action move", "not supported"),
    ("unknown-section", D, "(:action move", "(:foo) (:action move", "unknown domain section ':foo'"),
    ("predicate-twice", D, "(delivered ?i - item))", "(delivered ?i - item) (at ?x - room))", "declared twice"),
    ("undeclared-parent", D, "(:types room item)", "(:types room item - thing)", "undeclared parent type 'thing'"),
    ("constant-unknown-type", D, "(:types room item)", "(:types room item) (:constants home - place)",
     "unknown type 'place'"),
    ("constant-twice-two-types", D, "(:types room item)", "(:types room item) (:constants home - room home - item)",
     "declared twice with different types"),
    ("dash-at-end", D, "(:types room item)", "(:types room item -)", "'-' at the end"),
    ("oneof-in-precondition", D, "(connected ?from ?to))", "(oneof (at ?from) (at ?to)))", "only allowed in ':init'"),
    ("equality-three-args", D, "(connected ?from ?to))", "(= ?from ?to ?to))", "'=' takes two arguments"),
    ("unknown-action-keyword", D, ":observe (light-on ?r))", ":observes (light-on ?r))", "unknown keyword ':observes'"),
    ("keyword-without-value", D, ":observe (light-on ?r))", ":observe)", "needs a value"),
    ("list-for-keyword", D, ":precondition (at ?r)\n    :observe (light-on ?r))",
     "(at ?r) (light-on ?r))", ":parameters takes one value, found 3"),
    ("parameter-repeated", D, ":parameters (?from - room ?to - room)", ":parameters (?from - room ?from - room)",
     "repeated"),
    ("not-two-args-effect", D, ":effect (and (not (at ?from)) (at ?to)))", ":effect (and (not (at ?from) (at ?to))))",
     "'not' takes exactly one"),
    ("equality-effect", D, ":effect (light-on ?r))", ":effect (= ?r ?r))", "equality cannot be an effect"),
    ("not-a-define", D, DOMAIN, "(foo)", "expected '(define ...)'"),
    ("two-forms", D, DOMAIN, DOMAIN + "\n(define (domain x))", "more than one top-level form"),
    ("empty-domain", D, DOMAIN, "; nothing here\n", "no '(define (domain"),
    ("deep-precondition", D, ":precondition (at ?r)\n    :observe",
     ":precondition " + "(and " * 120 + "(at ?r)" + ")" * 120 + "\n    :observe", "nested more than 100"),
    ("unknown-object", P, "(lab lab)", "(lab labb)", "unknown object 'labb'"),
    ("object-unknown-type", P, "cup - item)", "cup - itm)", "unknown type 'itm'"),
    ("object-twice-two-types", P, "cup - item)", "cup - item hall - item)", "declared twice with different types"),
    ("object-is-constant-of-other-type", P, "cup - item)", "cup - item) (:foo)", "unknown problem section ':foo'"),
    ("no-init", P, "(:init", "(:inits", "unknown problem section ':inits'"),
    ("no-goal", P, "(:goal (delivered cup))", "", "has no ':goal' section"),
    ("metric", P, "(:goal (delivered cup))", "(:goal (delivered cup)) (:metric minimize (total-cost))",
     "':metric' is not supported"),
    ("true-and-false", P, "(at hall)", "(at hall) (not (at hall))", "stated both true and false"),
    ("true-and-uncertain", P, "(unknown (light-on store))", "(unknown (at hall))", "declared uncertain"),
    ("false-and-uncertain", P, "(unknown (light-on store))", "(unknown (light-on store)) (not (light-on store))",
     "declared uncertain"),
    ("empty-oneof", P, "(oneof (in cup kitchen) (in cup office) (in cup store))", "(oneof)", "can never hold"),
    ("forall-in-init", P, "(lab lab)", "(lab lab) (forall (?r - room) (lab ?r))", "not supported in ':init'"),
    ("equality-in-init", P, "(lab lab)", "(= lab lab)", "equality cannot appear in ':init'"),
    ("unknown-two-atoms", P, "(unknown (light-on store))", "(unknown (light-on store) (light-on lab))",
     "'unknown' takes exactly one atom"),
    ("not-two-atoms-init", P, "(at hall)", "(not (at hall) (at lab))", "'not' takes exactly one atom"),
    ("goal-arity", P, "(:goal (delivered cup))", "(:goal (delivered cup hall))", "takes 1 argument"),
    ("goal-unknown-predicate", P, "(:goal (delivered cup))", "(:goal (deliverd cup))", "unknown predicate 'deliverd'"),
    ("goal-unbound-variable", P, "(:goal (delivered cup))", "(:goal (delivered ?x))", "not bound"),
    ("goal-two-formulas", P, "(:goal (delivered cup))", "(:goal (delivered cup) (at lab))", "expected '(:goal FORMULA)'"),
    ("goal-type-mismatch", P, "(:goal (delivered cup))", "(:goal (delivered hall))", "expects 'item'"),
    ("domain-form", P, "(:domain fetch)", "(:domain)", "expected '(:domain NAME)'"),
    ("hidden-contradicts-belief", P, "(:hidden (in cup office))", "(:hidden (in cup office) (at lab))",
     "initial belief knows to be false"),
    ("hidden-violates-clause", P, "(:hidden (in cup office))", "(:hidden (in cup office) (in cup store))",
     "violates the initial clause"),
    ("hidden-with-not", P, "(:hidden (in cup office))", "(:hidden (not (in cup office)))", "'(not ...)' is not supported"),
    ("deep-goal", P, "(:goal (delivered cup))", "(:goal " + "(not " * 150 + "(delivered cup)" + ")" * 150 + ")",
     "nested more than 100"),
    ("deep-goal-10000", P, "(:goal (delivered cup))", "(:goal " + "(and " * 10000 + "(delivered cup)" + ")" * 10000 + ")",
     "nested more than 100"),
]
# Faults found only when the agent runs (compile reads no hidden worlds).
RUN_ONLY = {"hidden-contradicts-belief", "hidden-violates-clause"}


def _write_case(box, which, old, new):
    dom, prob = DOMAIN, PROBLEM
    if which == D:
        dom = _edit(dom, old, new) if old != DOMAIN else new
    else:
        prob = _edit(prob, old, new)
    box.write("case/domain.pddl", dom)
    box.write("case/problem.pddl", prob)


@pytest.mark.parametrize("command", ["contingent", "compile"])
@pytest.mark.parametrize("case, which, old, new, match", PDDL_FAULTS, ids=[c[0] for c in PDDL_FAULTS])
def test_bad_pddl_is_one_line_with_file_and_line(box, command, case, which, old, new, match):
    if command == "compile" and case in RUN_ONLY:
        pytest.skip("compile does not read hidden worlds")
    _write_case(box, which, old, new)
    r = box.expect_error(command, "case/domain.pddl", "case/problem.pddl", match=match)
    assert f"case/{which}.pddl" in r.message_lines[0]


def test_too_many_objects_is_refused_before_grounding(box):
    objects = " ".join(f"o{i}" for i in range(100_001))
    box.write("case/domain.pddl", DOMAIN)
    box.write("case/problem.pddl", _edit(PROBLEM, "cup - item)", f"cup {objects} - item)"))
    for command in ("contingent", "compile"):
        box.expect_error(command, "case/domain.pddl", "case/problem.pddl", match="more than 100,000 objects")


FILE_FAULTS = [
    ("missing-domain", "nope.pddl", "in/problem.pddl", "no such file"),
    ("missing-problem", "in/domain.pddl", "nope.pddl", "no such file"),
    ("domain-is-folder", "in", "in/problem.pddl", "is a directory"),
    ("problem-is-folder", "in/domain.pddl", "in", "is a directory"),
    ("binary-domain", "bin.pddl", "in/problem.pddl", "not a UTF-8 text file"),
    ("binary-problem", "in/domain.pddl", "bin.pddl", "not a UTF-8 text file"),
    ("problem-as-domain", "in/problem.pddl", "in/problem.pddl", "expected '(domain NAME)'"),
    ("domain-as-problem", "in/domain.pddl", "in/domain.pddl", "expected '(problem NAME)'"),
    ("domain-is-a-device", "/dev/zero", "in/problem.pddl", "is a device"),
    ("problem-is-a-device", "in/domain.pddl", "/dev/zero", "is a device"),
    ("domain-is-empty-device", "/dev/null", "in/problem.pddl", "is a device"),
]


@pytest.mark.parametrize("command", ["contingent", "compile"])
@pytest.mark.parametrize("case, domain, problem, match", FILE_FAULTS, ids=[c[0] for c in FILE_FAULTS])
def test_unreadable_inputs(box, command, case, domain, problem, match):
    box.write("bin.pddl", b"\xff\xfe(define \x00\x81")
    box.expect_error(command, domain, problem, match=match)


HIDDEN_FAULTS = [
    ("hidden-missing", None, "no such file"),
    ("hidden-empty", "", "holds no '(:hidden ...)' world"),
    ("hidden-wrong-form", "(define (problem x) (:init (at hall)))", "expected only '(:hidden ...)' forms"),
    ("hidden-unknown-object", "(:hidden (in cup attic))", "unknown object 'attic'"),
    ("hidden-bad-syntax", "(:hidden (in cup office)", "missing ')'"),
    ("hidden-top-symbol", "(foo)", "expected '(define (problem NAME) (:hidden ...) ...)'"),
]


@pytest.mark.parametrize("case, text, match", HIDDEN_FAULTS, ids=[c[0] for c in HIDDEN_FAULTS])
def test_bad_hidden_world_files(box, case, text, match):
    if text is not None:
        box.write("h.pddl", text)
    box.expect_error("contingent", "in/domain.pddl", "in/problem.pddl", "--hidden", "h.pddl", match=match)


LENIENT = [
    ("object-twice", P, "cup - item)", "cup cup - item)", "object 'cup' is declared twice"),
    ("other-domain-name", P, "(:domain fetch)", "(:domain fetch2)", "names domain 'fetch2'"),
    ("no-types-section", D, "(:types room item)", "", "the domain has no ':types' section"),
]


@pytest.mark.parametrize("case, which, old, new, warning", LENIENT, ids=[c[0] for c in LENIENT])
def test_pddl_found_in_the_wild_is_read_with_a_warning(box, case, which, old, new, warning):
    _write_case(box, which, old, new)
    r = box.run("contingent", "case/domain.pddl", "case/problem.pddl", "--runs", 1)
    assert r.code == 0 and any(warning in line for line in r.err.splitlines() if line.startswith("bklva: warning:"))
    r = box.run("compile", "case/domain.pddl", "case/problem.pddl", allowed=("compiled",))
    assert r.code == 0 and (box.root / "compiled" / "domain.pddl").is_file()


# ---------------------------------------------------------------- numeric options, every command

FETCH_ARGS = ("contingent", "in/domain.pddl", "in/problem.pddl")
OPTION_FAULTS = [
    *[(f"{cmd}-{opt}-{val}", (*base, opt, val), msg) for cmd, base in (("contingent", FETCH_ARGS), ("demo", ("demo",)))
      for opt, val, msg in (
          ("--planner-timeout", "nan", "--planner-timeout must be "),
          ("--planner-timeout", "inf", "--planner-timeout must be "),
          ("--planner-timeout", "0", "--planner-timeout must be "),
          ("--planner-timeout", "-3", "--planner-timeout must be "),
          ("--planner-memory", "0", "--planner-memory must be "),
          ("--planner-memory", "-5", "--planner-memory must be "),
          ("--seed", "-1", "--seed must be "),
          ("--runs", "0", "--runs must be "),
          ("--runs", "1000000000", "--runs must be "),
          ("--max-steps", "0", "--max-steps must be "),
          ("--max-worlds", "-1", "--max-worlds must be "),
          ("--alias", "no-such-alias", "unknown Fast Downward alias 'no-such-alias'"),
          ("--runs", "x", "invalid int value"),
          ("--translation", "z", "invalid choice"),
      )],
    *[(f"run-{'-'.join(extra)}", ("run", "cup-pick-place", *extra), msg) for extra, msg in (
        (("--seed", "-1"), "--seed must be "),
        (("--max-steps", "0"), "--max-steps must be "),
        (("--noise-wrong", "nan"), "--noise-wrong must be "),
        (("--noise-wrong", "1.5"), "--noise-wrong must be "),
        (("--noise-abstain", "-0.1"), "--noise-abstain must be "),
        (("--noise-abstain", "inf"), "--noise-abstain must be "),
        (("--samples", "0", "--perceiver", "vlm", "--model", "m", "--base-url", "http://127.0.0.1:9/v1"),
         "--samples must be "),
        (("--model-timeout", "inf", "--perceiver", "vlm", "--model", "m"), "--model-timeout must be "),
        (("--model-timeout", "0", "--perceiver", "vlm", "--model", "m"), "--model-timeout must be "),
        (("--perceiver", "vlm"), "this needs a model"),
        (("--goal-text", "put it away"), "this needs a model"),
        (("--perceiver", "human"), "invalid choice"),
        (("--size", "cups"), "--size expects KEY=VALUE"),
        (("--size", "cups=two"), "'two' is not an integer"),
        (("--size", "plates=2"), "has no size 'plates'"),
        (("--size", "cups=0"), "must be an integer from"),
        (("--size", "cups=100000"), "must be an integer from"),
        (("--size", "=3"), "--size expects KEY=VALUE"),
        (("--confidence", "nan"), "--confidence must be a number in (0.5, 1)"),
        (("--confidence", "0.4"), "--confidence must be a number in (0.5, 1)"),
        (("--assume-wrong", "0.5"), "--assume-wrong must be a number in [0, 0.5)"),
        (("--assume-wrong", "-0.1"), "--assume-wrong must be a number in [0, 0.5)"),
    )],
    ("run-unknown-task", ("run", "cup-pick-plac"), "did you mean 'cup-pick-place'"),
    ("run-no-task", ("run",), "name a task"),
    ("run-rise-missing", ("run", "--rise", "nope"), "nope"),
    *[(f"goal-{'-'.join(extra)}", ("goal", "put the cups in the box", *extra), msg) for extra, msg in (
        (("--task", "cup-pick-place"), "this needs a model"),
        (("--task", "nope", "--model", "m"), "unknown task 'nope'"),
        (("--task", "cup-pick-place", "--model", "m", "--attempts", "0"), "--attempts must be "),
        (("--task", "cup-pick-place", "--model", "m", "--model-timeout", "nan"), "--model-timeout must be "),
        (("--model", "m"), "arguments are required: --task"),
    )],
    *[(f"eval-{'-'.join(extra)}", ("eval", "--out", "ev", "--no-progress", *extra), msg) for extra, msg in (
        (("--max-steps", "0"), "--max-steps must be "),
        (("--samples", "0"), "--samples must be "),
        (("--seeds", "0"), "--seeds must be "),
        (("--workers", "0"), "--workers must be "),
        (("--seeds", "1000000000"), "--seeds must be "),
        (("--seeds", "600000", "--methods", "bklva,random"), "that is 4,800,000 episodes"),
        (("--noise-wrong", "0,nan"), "--noise-wrong must be "),
        (("--noise-wrong", "0,2"), "--noise-wrong must be "),
        (("--noise-wrong", "a,b"), "--noise-wrong expects numbers"),
        (("--model-timeout", "inf"), "--model-timeout must be "),
        (("--methods", "bklva,nope"), "unknown method 'nope'"),
        (("--tasks", "cup-pick-place,nope"), "unknown task 'nope'"),
        (("--methods", "vlm-e2e"), "need a model"),
        (("--confidence", "inf"), "--confidence must be a number in (0.5, 1)"),
        (("--assume-wrong", "nan"), "--assume-wrong must be a number in [0, 0.5)"),
        (("--methods", "bklva-vlm", "--model", "m", "--no-render"), "needs the rendered views"),
    )],
    *[(f"rise-{'-'.join(extra)}", ("rise", "export", "cup-pick-place", "rx", *extra), msg) for extra, msg in (
        (("--max-states", "0"), "--max-states must be "),
        (("--seed", "-2"), "--seed must be "),
        (("--size", "cups=x"), "'x' is not an integer"),
    )],
    ("compile-bad-translation", ("compile", "in/domain.pddl", "in/problem.pddl", "--translation", "auto"), "invalid choice"),
    ("no-command", (), "required"),
    ("unknown-command", ("fly",), "invalid choice"),
    ("tasks-extra-argument", ("tasks", "more"), "unrecognized arguments"),
]


@pytest.mark.parametrize("case, args, match", OPTION_FAULTS, ids=[c[0] for c in OPTION_FAULTS])
def test_bad_options_are_bad_input_before_any_work(box, case, args, match):
    r = box.expect_error(*args, match=match)
    assert r.out == ""  # refused before a header, a table or a step was printed


# ---------------------------------------------------------------- where output goes

def test_compile_by_default_writes_a_folder_of_its_own(box):
    box.write("case/domain.pddl", DOMAIN)
    box.write("case/problem.pddl", PROBLEM)
    r = box.run("compile", "case/domain.pddl", "case/problem.pddl", allowed=("compiled",))
    assert r.code == 0 and "compiled/domain.pddl" in r.out


OUTPUT_FAULTS = [
    ("compile-over-inputs", ("compile", "in/domain.pddl", "in/problem.pddl", "--out", "in"), "replace the input file"),
    ("compile-over-inputs-dotdot", ("compile", "in/domain.pddl", "in/problem.pddl", "--out", "in/../in"),
     "replace the input file"),
    ("compile-into-a-file", ("compile", "in/domain.pddl", "in/problem.pddl", "--out", "in/domain.pddl/x"),
     "not a directory"),
    ("compile-onto-a-folder", ("compile", "in/domain.pddl", "in/problem.pddl", "--out", "hasdir"), "it is a folder"),
    *[(f"{name}-json-{kind}", (*args, "--json", target), msg)
      for name, args in (("contingent", (*FETCH_ARGS, "--runs", "1")), ("demo", ("demo", "--runs", "1")),
                         ("run", ("run", "cup-pick-place", "--no-render", "--quiet")))
      for kind, target, msg in (("device", "/dev/full", "not a regular file"),
                                ("folder", "in", "it is a folder"),
                                ("missing-parent", "nope/out.json", "folder 'nope' does not exist"),
                                ("trailing-slash", "out/", "names a folder"))],
    ("run-json-over-its-record", ("run", "cup-pick-place", "--no-render", "--quiet", "--out", "new",
                                  "--json", "new/episode.jsonl"), "would replace the episode record"),
    ("run-out-nonempty", ("run", "cup-pick-place", "--no-render", "--quiet", "--out", "earlier"), "not empty"),
    ("run-out-nonempty-foreign", ("run", "cup-pick-place", "--no-render", "--quiet", "--out", "in", "--overwrite"),
     "does not look like an earlier record"),
    ("run-out-is-a-file", ("run", "cup-pick-place", "--no-render", "--quiet", "--out", "in/domain.pddl"),
     "not a folder"),
    ("eval-out-is-a-file", ("eval", "--out", "in/domain.pddl", "--no-progress", "--seeds", "1"), "cannot create"),
    ("report-out-device", ("report", "earlier", "--out", "/dev/full"), "not a regular file"),
    ("report-out-over-the-record", ("report", "earlier", "--out", "earlier/episode.jsonl"), "replace the record's own"),
    ("contingent-json-over-the-domain", (*FETCH_ARGS, "--runs", "1", "--json", "in/domain.pddl"),
     "would replace the input file"),
    ("contingent-json-over-the-problem", (*FETCH_ARGS, "--runs", "1", "--json", "in/../in/problem.pddl"),
     "would replace the input file"),
]


@pytest.mark.parametrize("case, args, match", OUTPUT_FAULTS, ids=[c[0] for c in OUTPUT_FAULTS])
def test_output_is_never_written_over_what_it_must_not_replace(box, case, args, match):
    box.write("hasdir/domain.pddl/keep", "a folder where a file would go")
    box.write("earlier/episode.jsonl", '{"type": "episode", "task": "cup-pick-place"}\n')
    box.write("earlier/images/step000_body.png", b"\x89PNG")
    box.expect_error(*args, match=match)
    assert os.path.exists("/dev/full") and not os.path.isfile("/dev/full")


def test_run_out_overwrite_replaces_the_earlier_record_only(box):
    box.write("earlier/episode.jsonl", '{"type": "episode", "task": "sort-weight"}\n')
    box.write("earlier/images/step099_body.png", b"\x89PNG old")
    box.write("earlier/report.html", "<p>old</p>")
    box.write("earlier/notes.txt", "the user's own file")
    r = box.run("run", "cup-pick-place", "--no-render", "--quiet", "--out", "earlier", "--overwrite",
                allowed=("earlier",))
    assert r.code == 0
    first = json.loads((box.root / "earlier" / "episode.jsonl").read_text().splitlines()[0])
    assert first["task"] == "cup-pick-place"
    assert not (box.root / "earlier" / "report.html").exists()
    assert not (box.root / "earlier" / "images" / "step099_body.png").exists()
    assert (box.root / "earlier" / "notes.txt").read_text() == "the user's own file"


def test_json_is_written_in_one_step_and_leaves_no_temporary_file(box):
    box.write("out.json", "old")
    r = box.run(*FETCH_ARGS, "--runs", "1", "--json", "out.json", allowed=("out.json",))
    assert r.code == 0 and json.loads((box.root / "out.json").read_text())["summary"]["solved"] == 1
    assert sorted(p.name for p in box.root.iterdir()) == ["in", "out.json"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_json_into_a_read_only_folder(box):
    ro = box.root / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        box.expect_error(*FETCH_ARGS, "--runs", "1", "--json", "ro/x.json", match="no permission")
    finally:
        ro.chmod(0o700)


# ---------------------------------------------------------------- reports

def _episode_lines():
    return [{"type": "episode", "task": "cup-pick-place", "seed": 0, "sizes": {}, "noise": {}},
            {"type": "step", "step": 1, "action": "(a)", "belief": {}},
            {"type": "summary", "success": True, "reason": "goal known", "executed": 1, "optimal": 1, "spl": 1.0,
             "replans": []}]


def _jsonl(docs):
    return "".join(json.dumps(d) + "\n" for d in docs)


REPORT_FAULTS = [
    ("no-folder", "nope", None, "no such folder"),
    ("not-a-record", "empty", None, "not a bklva record"),
    ("bad-json-middle", "ep", lambda: _jsonl(_episode_lines()[:1]) + "{oops\n" + _jsonl(_episode_lines()[1:]),
     "episode.jsonl:2: not a JSON line"),
    ("not-an-object", "ep", lambda: _jsonl(_episode_lines()) + "[1, 2]\n", "episode.jsonl:4: expected a JSON object"),
    ("step-not-int", "ep", lambda: _jsonl([_episode_lines()[0], {"type": "step", "step": "one"}]),
     "field 'step' should be an integer"),
    ("answers-wrong-shape", "ep", lambda: _jsonl([_episode_lines()[0], {"type": "step", "step": 1, "answers": [1]}]),
     "field 'answers' should be"),
    ("empty-record", "ep", lambda: "", "the episode record is empty"),
    ("not-utf8", "ep", lambda: b"\xff\xfe\x00", "not UTF-8"),
    ("results-bad-field", "ev", lambda: json.dumps({"key": "a", "task": 3, "spl": "high"}) + "\n",
     "field 'spl' should be a number"),
]


@pytest.mark.parametrize("case, folder, content, match", REPORT_FAULTS, ids=[c[0] for c in REPORT_FAULTS])
def test_bad_records_are_refused_with_file_and_line(box, case, folder, content, match):
    (box.root / "empty").mkdir()
    if content is not None:
        name = "results.jsonl" if folder == "ev" else "episode.jsonl"
        box.write(f"{folder}/{name}", content())
    box.expect_error("report", folder, match=match)


@pytest.mark.parametrize("kind", ["episode", "evaluation"])
def test_report_shows_a_record_cut_by_a_kill_and_says_so(box, kind):
    if kind == "episode":
        box.write("rec/episode.jsonl", _jsonl(_episode_lines())[:-25])
    else:
        row = {"key": "k", "task": "cup-pick-place", "method": "bklva", "seed": 0, "noise_wrong": 0.0,
               "success": True, "spl": 1.0, "episode_dir": None}
        box.write("rec/results.jsonl", _jsonl([row]) + '{"key": "k2", "ta')
    r = box.run("report", "rec", allowed=("rec/report.html", "rec/index.html"))
    assert r.code == 0 and "the last line is incomplete" in r.err
    page = (box.root / "rec" / ("report.html" if kind == "episode" else "index.html")).read_text()
    assert "the last line is incomplete" in page


@pytest.mark.parametrize("episode_dir", ["../outside", "ABSOLUTE", "link", "."])
def test_report_never_follows_an_episode_out_of_the_evaluation(box, episode_dir):
    box.write("outside/episode.jsonl", _jsonl(_episode_lines()))
    (box.root / "ev").mkdir()
    os.symlink(box.root / "outside", box.root / "ev" / "link")
    target = str(box.root / "outside") if episode_dir == "ABSOLUTE" else episode_dir
    row = {"key": "k", "task": "cup-pick-place", "method": "bklva", "seed": 0, "noise_wrong": 0.0, "success": True,
           "spl": 1.0, "episode_dir": target}
    box.write("ev/results.jsonl", _jsonl([row]))
    r = box.run("report", "ev", allowed=("ev/index.html",))
    assert r.code == 0
    assert "not followed" in (box.root / "ev" / "index.html").read_text()
    assert not (box.root / "outside" / "report.html").exists()


# ---------------------------------------------------------------- RISE

RISE_FAULTS = [
    ("check-missing", ("rise", "check", "nope"), "problem(s) in nope"),
    ("check-no-index", ("rise", "check", "in"), "problem(s) in in"),
    ("check-bad-json", ("rise", "check", "bad"), "problem(s) in bad"),
]


@pytest.mark.parametrize("case, args, match", RISE_FAULTS, ids=[c[0] for c in RISE_FAULTS])
def test_rise_check_lists_problems_and_fails(box, case, args, match):
    box.write("bad/rise.json", "{not json")
    r = box.run(*args)
    assert r.code == 2 and r.err.strip().splitlines()[-1].startswith("bklva: ") and match in r.err


def test_rise_export_into_a_non_empty_folder_names_the_flag(box):
    box.write("full/x.txt", "keep")
    r = box.expect_error("rise", "export", "cup-pick-place", "full", match="--overwrite")
    assert "overwrite=True" not in r.message_lines[0].replace("(overwrite=True in Python)", "")


# ---------------------------------------------------------------- numbers: every numeric option, from the parser

# The least arguments each command needs, so that only the option under test is wrong.
COMMAND_BASE = {
    "contingent": FETCH_ARGS, "demo": ("demo",), "run": ("run", "cup-pick-place", "--no-render"),
    "eval": ("eval", "--out", "ev", "--no-progress"), "goal": ("goal", "tidy up", "--task", "cup-pick-place"),
    "rise new": ("rise", "new", "rx", "--task", "cup-pick-place"), "rise export": ("rise", "export", "cup-pick-place", "rx"),
}


def _numeric_options():
    import argparse

    from bklva.cli import build_parser

    def walk(parser, path):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    yield from walk(sub, (*path, name))
            elif action.type in (int, float) and action.option_strings:
                yield " ".join(path), action
    return list(walk(build_parser(), ()))


def _bad_values(dest: str, kind) -> list[str]:
    from bklva.limits import RANGES

    r = RANGES[dest]
    if kind is int:
        out = [str(int(r.least) - 1), str(int(r.most) + 1), "9223372036854775808", "-9223372036854775809"]
    else:
        out = ["nan", "inf", "-inf", "1e300", "-1e300", "1e308"]
        if r.open_low:
            out.append(repr(float(r.least)))
        if r.open_high:
            out.append(repr(float(r.most)))
    return out


NUMBER_FAULTS = [(f"{cmd}-{a.option_strings[-1]}-{v}", cmd, a.option_strings[-1], v)
                 for cmd, a in _numeric_options() for v in _bad_values(a.dest, a.type)]


def test_every_numeric_option_has_a_stated_range():
    from bklva.limits import RANGES

    from bklva.cli import build_parser, numeric_options

    missing = sorted(option for dest, option in numeric_options(build_parser()).items() if dest not in RANGES)
    assert not missing, f"numeric options without a range in bklva.limits.RANGES: {missing}"
    assert {cmd for cmd, _ in _numeric_options()} <= set(COMMAND_BASE)


@pytest.mark.parametrize("case, command, option, value", NUMBER_FAULTS, ids=[c[0] for c in NUMBER_FAULTS])
def test_a_number_out_of_its_range_is_one_line_before_any_work(box, case, command, option, value):
    r = box.expect_error(*COMMAND_BASE[command], f"{option}={value}", match=option)
    assert "must be" in r.message_lines[0] and r.out == ""


CONFIG_FAULTS = [
    ("planner-timeout", "bklva.planners.fast_downward", "FastDownwardConfig", {"time_limit": 1e300}),
    ("planner-memory", "bklva.planners.fast_downward", "FastDownwardConfig", {"memory_limit_mb": 9223372036854775808}),
    ("sensing-cost", "bklva.agent.contingent", "AgentConfig", {"sensing_cost": 1e308}),
    ("assumption-weight", "bklva.agent.contingent", "AgentConfig", {"assumption_weight": float("nan")}),
    ("max-worlds", "bklva.agent.contingent", "AgentConfig", {"max_worlds": 0}),
    ("seed-bool", "bklva.agent.contingent", "AgentConfig", {"seed": True}),
    ("model-timeout", "bklva.app.registry", "ModelOptions", {"timeout": float("inf")}),
]


@pytest.mark.parametrize("case, module, cls, fields", CONFIG_FAULTS, ids=[c[0] for c in CONFIG_FAULTS])
def test_the_python_api_checks_the_same_ranges(case, module, cls, fields):
    import importlib

    from bklva.errors import BklvaError
    from bklva.limits import OptionError

    with pytest.raises(OptionError, match=f"--{case.split('-bool')[0]}") as info:
        getattr(importlib.import_module(module), cls)(**fields)
    assert isinstance(info.value, BklvaError) and isinstance(info.value, ValueError)


def test_eval_config_checks_the_same_ranges():
    from bklva.app.runner import EvalConfig, check_config
    from bklva.limits import OptionError

    for fields in ({"seeds": 0}, {"workers": 10**9}, {"model_timeout": 1e300}, {"noise_wrong": (0.0, float("nan"))},
                   {"model_rate": float("inf")}, {"confidence": 1.0}):
        with pytest.raises(OptionError):
            check_config(EvalConfig(tasks=("cup-pick-place",), methods=("random",), **fields))


# ---------------------------------------------------------------- empty strings, empty lists, items twice

EMPTY_FAULTS = [
    ("contingent-json", (*FETCH_ARGS, "--json", ""), "--json needs a value"),
    ("contingent-json-blank", (*FETCH_ARGS, "--json", "  "), "--json needs a value"),
    ("contingent-domain", ("contingent", "", "in/problem.pddl"), "DOMAIN needs a value"),
    ("contingent-hidden", (*FETCH_ARGS, "--hidden", ""), "--hidden needs a value"),
    ("contingent-alias", (*FETCH_ARGS, "--alias", ""), "--alias needs a value"),
    ("run-json", ("run", "cup-pick-place", "--json", ""), "--json needs a value"),
    ("run-out", ("run", "cup-pick-place", "--out", ""), "--out needs a value"),
    ("run-goal-text", ("run", "cup-pick-place", "--goal-text", ""), "--goal-text needs a value"),
    ("run-size", ("run", "cup-pick-place", "--size", ""), "--size needs a value"),
    ("run-model", ("run", "cup-pick-place", "--model", ""), "--model needs a value"),
    ("compile-out", ("compile", "in/domain.pddl", "in/problem.pddl", "--out", ""), "--out needs a value"),
    ("eval-tasks", ("eval", "--tasks", ""), "--tasks needs a value"),
    ("eval-tasks-commas", ("eval", "--tasks", ",,,"), "--tasks names no task"),
    ("eval-tasks-gap", ("eval", "--tasks", "cup-pick-place,,sort-weight"), "--tasks has an empty item"),
    ("eval-methods", ("eval", "--methods", ""), "--methods needs a value"),
    ("eval-methods-comma", ("eval", "--methods", ","), "--methods names no method"),
    ("eval-noise", ("eval", "--noise-wrong", ""), "--noise-wrong needs a value"),
    ("eval-noise-commas", ("eval", "--noise-wrong", " , "), "--noise-wrong names no rate"),
    ("eval-out", ("eval", "--out", ""), "--out needs a value"),
    ("report-out", ("report", "earlier", "--out", ""), "--out needs a value"),
    ("goal-text", ("goal", "", "--task", "cup-pick-place"), "TEXT needs a value"),
    ("rise-folder", ("rise", "check", ""), "DIR needs a value"),
    ("rise-import-type", ("rise", "import", "a", "b", "--type", ""), "--type needs a value"),
]
DUPLICATE_FAULTS = [
    ("tasks-twice", ("eval", "--tasks", "cup-pick-place,cup-pick-place"), "names 'cup-pick-place' twice"),
    ("tasks-twice-spaced", ("eval", "--tasks", "sort-weight, sort-weight"), "names 'sort-weight' twice"),
    ("methods-twice", ("eval", "--methods", "bklva,random,bklva"), "names 'bklva' twice"),
    ("rate-twice", ("eval", "--noise-wrong", "0,0"), "names '0' twice"),
    ("size-twice", ("run", "cup-pick-place", "--size", "cups=2", "--size", "cups=3"), "--size cups is given twice"),
    ("eval-size-twice", ("eval", "--size", "cups=2", "--size", "cups=2"), "--size cups is given twice"),
    ("type-twice", ("rise", "import", "src", "dst", "--type", "t=surface", "--type", "t=item"),
     "--type t is given twice"),
    ("rate-twice-written-otherwise", ("eval", "--noise-wrong", "0.1,0.10,1e-1"), "names the rate 0.1 twice"),
]


@pytest.mark.parametrize("case, args, match", EMPTY_FAULTS + DUPLICATE_FAULTS,
                         ids=[c[0] for c in EMPTY_FAULTS + DUPLICATE_FAULTS])
def test_empty_values_and_items_twice_are_one_line(box, case, args, match):
    r = box.expect_error(*args, match=match)
    assert r.out == ""


def test_scripted_pointing_may_be_empty():
    from bklva.cli import EMPTY_ALLOWED

    assert EMPTY_ALLOWED == {"scripted_pointing"}  # '' is its exact setting; nothing else is ever empty


# ---------------------------------------------------------------- compile: never over the user's files, never out

def test_compile_never_replaces_a_file_it_did_not_write(box):
    box.write("domain.pddl", "(define (domain mine))  ; the user's own")
    box.expect_error("compile", "in/domain.pddl", "in/problem.pddl", "--out", ".", match="bklva did not write it")
    assert (box.root / "domain.pddl").read_text().endswith("the user's own")
    r = box.run("compile", "in/domain.pddl", "in/problem.pddl", "--out", ".", "--overwrite",
                allowed=("domain.pddl", "problem.pddl"))
    assert r.code == 0 and "(:action" in (box.root / "domain.pddl").read_text()
    r = box.run("compile", "in/domain.pddl", "in/problem.pddl", "--out", ".", allowed=("domain.pddl", "problem.pddl"))
    assert r.code == 0  # its own earlier output it replaces


@pytest.mark.parametrize("name", ["domain.pddl", "problem.pddl"])
def test_compile_never_writes_through_a_link_in_its_folder(box, name):
    box.write("outside/target.pddl", "kept")
    (box.root / "compiled").mkdir()
    os.symlink(box.root / "outside" / "target.pddl", box.root / "compiled" / name)
    box.expect_error("compile", "in/domain.pddl", "in/problem.pddl", match="symbolic link")
    assert (box.root / "outside" / "target.pddl").read_text() == "kept"


# ---------------------------------------------------------------- files: names, devices, FIFOs, full disks

def test_a_name_longer_than_the_file_system_allows_is_one_line(box):
    for args in ((*FETCH_ARGS, "--runs", "1"), ("run", "cup-pick-place", "--no-render", "--quiet")):
        box.expect_error(*args, "--json", "x" * 300 + ".json", match="more than a file system allows")
    box.expect_error("compile", "in/domain.pddl", "in/problem.pddl", "--out", "y" * 300, match="cannot")
    box.expect_error("run", "cup-pick-place", "--no-render", "--quiet", "--out", "z" * 300, match="cannot")


@pytest.mark.parametrize("record", ["episode.jsonl", "results.jsonl"])
def test_a_fifo_given_as_a_record_is_refused_not_waited_on(box, record):
    (box.root / "rec").mkdir()
    os.mkfifo(box.root / "rec" / record)
    box.expect_error("report", "rec", match="not a bklva record")


def test_a_fifo_record_read_directly_is_refused(box):
    from bklva.errors import BklvaError
    from bklva.evaluation.records import read_episode

    os.mkfifo(box.root / "episode.jsonl")
    with pytest.raises(BklvaError, match="not a regular file"):
        read_episode(box.root / "episode.jsonl")


@pytest.mark.parametrize("record", ["episode.jsonl", "results.jsonl"])
def test_deeply_nested_records_are_one_line(box, record):
    deep = "[" * 100_000 + "]" * 100_000
    line = '{"type": "episode", "x": ' + deep + "}\n" if record == "episode.jsonl" else '{"key": ' + deep + "}\n"
    box.write(f"rec/{record}", line)
    box.expect_error("report", "rec", match="nested more than 100 deep")


def _full_after(n_writes: int):
    """``open`` for bklva.evaluation.records whose files fail with ENOSPC after ``n_writes`` writes."""
    import builtins
    import errno

    class Full:
        def __init__(self, fh):
            self.fh, self.left = fh, n_writes

        def write(self, text):
            self.left -= 1
            if self.left < 0:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return self.fh.write(text)

        def __getattr__(self, name):
            return getattr(self.fh, name)

    return lambda *a, **k: Full(builtins.open(*a, **k))


def test_a_full_disk_under_run_out_is_one_line_and_leaves_nothing(box, monkeypatch):
    import bklva.evaluation.records as records

    monkeypatch.setattr(records, "open", _full_after(3), raising=False)
    box.expect_error("run", "cup-pick-place", "--no-render", "--quiet", "--out", "rec", match="no space left on device")
    assert not (box.root / "rec").exists()


def test_a_full_disk_under_a_file_write_leaves_the_old_file_and_no_temporary(box, monkeypatch):
    import errno

    import bklva.outputs as outputs
    from bklva.errors import BklvaError

    box.write("out.json", "old")

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(outputs.os, "fsync", full)
    with pytest.raises(BklvaError, match="No space left on device"):
        outputs.write_atomic(box.root / "out.json", "new", "the runs")
    assert (box.root / "out.json").read_text() == "old"
    assert sorted(p.name for p in box.root.iterdir()) == ["in", "out.json"]


@pytest.mark.parametrize("command", [("tasks",), ("demo", "--runs", "1"), ("--version",)])
def test_standard_output_that_cannot_be_written_is_one_line(tmp_path, command):
    import subprocess

    if command == ("--version",):
        pytest.skip("argparse prints the version itself")
    with open("/dev/full", "w") as full:
        r = subprocess.run([sys.executable, "-m", "bklva.cli", *command], stdout=full, stderr=subprocess.PIPE,
                           text=True, timeout=600, cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.strip() == "bklva: error: cannot write to standard output: No space left on device", r.stderr


# ---------------------------------------------------------------- ids used as path parts

@pytest.mark.parametrize("name", ["../../x", "..", ".", "", "a/b", "a\\b", "nul\x00", "line\nbreak", "x" * 256,
                                  "é" * 128])
def test_ids_used_as_path_parts_are_plain_names(name):
    from bklva.errors import BklvaError
    from bklva.outputs import check_name

    with pytest.raises(BklvaError, match="cannot name a file"):
        check_name(name, "a state id")


@pytest.mark.parametrize("name", ["s0", "state-12", "cup_1.png", "é" * 127, "x" * 255])
def test_plain_names_pass(name):
    from bklva.outputs import check_name

    assert check_name(name) == name


# ---------------------------------------------------------------- benchmark quick looks never replace a page's data

QUICK_LOOKS = [
    ("hidden_causes.py", ("--sizes", "2"), ("docs/data/hidden-causes.json", "docs/hidden-causes.md")),
    ("hidden_causes.py", ("--runs", "1"), ("docs/data/hidden-causes.json", "docs/hidden-causes.md")),
    ("belief_tracking.py", ("--only", "clog"), ("docs/data/belief-tracking.json", "docs/belief-tracking.md")),
    ("clg.py", ("--only", "clog"), ("docs/benchmarks.md",)),
    ("plan_quality.py", ("--runs", "1"), ("docs/plan-quality.md",)),
    ("throughput.py", ("--seeds", "1"), ("docs/data/throughput.json", "docs/distributed.md")),
]


@pytest.mark.parametrize("script, args, committed", QUICK_LOOKS, ids=[f"{s}{' '.join(a)}" for s, a, _ in QUICK_LOOKS])
def test_a_partial_benchmark_run_never_replaces_the_committed_page(script, args, committed):
    import hashlib
    import subprocess
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    before = {c: hashlib.sha256((repo / c).read_bytes()).hexdigest() for c in committed if (repo / c).exists()}
    r = subprocess.run([sys.executable, str(repo / "benchmarks" / script), *args], capture_output=True, text=True,
                       timeout=600, cwd=repo)
    assert r.returncode == 2 and "partial run" in r.stderr and "--force" in r.stderr, r.stderr
    assert {c: hashlib.sha256((repo / c).read_bytes()).hexdigest() for c in before} == before


@pytest.mark.parametrize("args", [("rise", "export", "cup-pick-place", "rx", "--max-states", "3"),
                                  ("rise", "new", "rx", "--task", "cup-pick-place")])
def test_a_second_writer_into_a_dataset_folder_is_refused(box, args):
    from bklva.outputs import folder_lock

    (box.root / "rx").mkdir()
    with folder_lock(box.root / "rx"):  # what a first 'bklva rise export' holds while it writes
        box.expect_error(*args, match="another bklva is writing into this folder")
    assert list((box.root / "rx").iterdir()) == []


def test_a_refused_dataset_command_leaves_no_empty_folder(box):
    box.expect_error("rise", "fill", "nope", match="nope")
    assert not (box.root / "nope").exists()


# ---------------------------------------------------------------- whole folders at once (for rise export and others)

def test_a_staged_folder_replaces_its_target_only_when_whole(tmp_path):
    import errno

    from bklva.errors import BklvaError
    from bklva.outputs import staged_folder

    target = tmp_path / "ds"
    target.mkdir()
    (target / "rise.json").write_text("old")
    with pytest.raises(BklvaError, match="No space left on device"):
        with staged_folder(target, "the dataset") as tmp:
            (tmp / "rise.json").write_text("half")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert (target / "rise.json").read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    with pytest.raises(KeyError):
        with staged_folder(target) as tmp:
            raise KeyError("a bug")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    with staged_folder(target) as tmp:
        (tmp / "rise.json").write_text("new")
    assert (target / "rise.json").read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_a_locked_folder_made_for_a_write_that_failed_is_removed(tmp_path):
    from bklva.errors import BklvaError
    from bklva.outputs import folder_lock, locked_folder

    with pytest.raises(BklvaError, match="refused"):
        with locked_folder(tmp_path / "new"):
            raise BklvaError("refused")
    assert not (tmp_path / "new").exists()
    with locked_folder(tmp_path / "new") as d:
        (d / "x").write_text("kept")
        with pytest.raises(BklvaError, match="another bklva is writing"):
            with folder_lock(d):
                pass
    assert (tmp_path / "new" / "x").read_text() == "kept"
    with folder_lock(tmp_path / "new"):  # released when the block ended
        pass
