"""LW1's dialect (state variables, sensing models, hidden worlds) read into bklva's model and run closed loop.

The files under tests/data/lw1/ are small ones written for these tests in that dialect."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from bklva.errors import PDDLSemanticError, PDDLSyntaxError, UnsupportedFeatureError
from bklva.evaluation.contingent import run_contingent
from bklva.evaluation.verify import verify_run
from bklva.pddl import lw1
from bklva.pddl.ground import ground
from bklva.pddl.model import Atom, Literal
from bklva.pddl.reader import load_task, parse_domain, parse_problem
from conftest import write

COINS = Path(__file__).parent / "data" / "lw1" / "coins"
DOMAIN = (COINS / "d.pddl").read_text()
PROBLEM = (COINS / "p.pddl").read_text()


def coins():
    return load_task(COINS / "d.pddl", COINS / "p.pddl", COINS / "hidden.pddl")


def test_variables_become_oneof_clauses_and_facts():
    task, warnings = coins()
    assert warnings == []
    p = task.problem
    clauses = {frozenset(str(l) for l in c.literals) for c in p.clauses}
    # coin-pos: holding, stored and (coin-at k1 c1) are stated false, three cells are left
    assert clauses == {
        frozenset({"(coin-at k1 c2)", "(coin-at k1 c3)", "(coin-at k1 c4)"}),
        frozenset({"(color k1 gold)", "(color k1 silver)"}),
    }
    assert all(c.kind == "oneof" for c in p.clauses)
    assert Atom("at", ("c1",)) in p.facts  # robot-pos is known: no clause for it
    assert [v.name for v in task.domain.variables] == ["robot-pos", "coin-pos", "coin-col"]
    # the four (:hidden ...) forms of the hidden file are four worlds
    assert [sorted(map(str, w.atoms)) for w in p.hidden][0] == ["(coin-at k1 c2)", "(color k1 gold)"]
    assert len(p.hidden) == 4


def test_sensing_models_become_sensing_actions():
    task, _ = coins()
    acts = {a.name: a for a in task.domain.actions}
    assert set(acts) == {"look", "move", "move-sense-coin-at", "pick", "check-color", "store"}
    # a pure sensing action keeps its name; its forall variable becomes a parameter
    assert acts["look"].observe == Atom("coin-at", ("?k", "?a"))
    assert acts["look"].params == (("?a", "cell"), ("?k", "coin"))
    # an acting action keeps its effects and loses its sensing to a sensing action of its own,
    # applicable where the move leaves the robot
    assert not acts["move"].is_sensing and acts["move"].effects
    s = acts["move-sense-coin-at"]
    assert s.observe == Atom("coin-at", ("?k", "?b")) and not s.effects
    assert str(s.precondition.args[-1]) == "(at ?b)"
    assert Atom("at", ("?a",)) not in s.precondition.args  # the move deletes it
    # (:variable (coin-col ?k)) senses the colour atom, one parameter per value
    assert acts["check-color"].observe == Atom("color", ("?k", "?c"))


def test_grounds_and_runs_closed_loop_verified():
    task, _ = coins()
    g = ground(task)
    assert sorted(map(str, g.uncertain)) == ["(coin-at k1 c2)", "(coin-at k1 c3)", "(coin-at k1 c4)",
                                            "(color k1 gold)", "(color k1 silver)"]
    records = run_contingent(task)
    assert len(records) == 4
    for r in records:
        assert r.verified == "ok" and r.solved, (r.world, r.reason, r.verified)
        # the coin ends in the bin of its colour, so the colour was sensed in every world
        assert any(a["action"].startswith("(check-color") for a in r.actions)


def test_cli_contingent_on_lw1_files(tmp_path):
    out = tmp_path / "runs.json"
    r = subprocess.run([sys.executable, "-m", "bklva.cli", "contingent", COINS / "d.pddl", COINS / "p.pddl",
                        "--hidden", COINS / "hidden.pddl", "--json", out], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[-2].split()[:2] == ["all", "4/4"]
    doc = json.loads(out.read_text())
    g = ground(coins()[0])
    for run in doc["runs"]:
        world = frozenset(Atom(s[1:-1].split()[0], tuple(s[1:-1].split()[1:])) for s in run["hidden"])
        # the record names the source action; bklva's own sensing action beside it where they differ
        steps = [SimpleNamespace(action=a.get("bklva_action", a["action"]), value=a.get("value"))
                 for a in run["actions"]]
        assert verify_run(g, world, steps).ok


def test_negative_model_alone_and_clashing_quantified_variable():
    text = DOMAIN.replace("(model-for (coin-seen ?k ?a) (seen ?k ?a) (coin-at ?k ?a))",
                          "(model-for (coin-seen ?k ?a) (not (seen ?k ?a)) (not (coin-at ?k ?a)))")
    text = text.replace("(:action look\n    :parameters (?a - cell)", "(:action look\n    :parameters (?a - cell ?k - coin)")
    assert text != DOMAIN
    d = parse_domain(text)
    look = d.action("look")
    assert look.params == (("?a", "cell"), ("?k", "coin"), ("?k-1", "coin"))
    assert look.observe == Atom("coin-at", ("?k-1", "?a"))


def test_problem_stating_the_value_keeps_it_and_a_lone_value_is_a_fact(tmp_path):
    d = parse_domain(DOMAIN)
    text = PROBLEM.replace("(not (coin-at k1 c1))", "(not (coin-at k1 c1)) (not (coin-at k1 c2)) (not (coin-at k1 c3))")
    p, _ = parse_problem(text.replace("(at c1)", "(at c1) (color k1 gold)"), d)
    assert Atom("coin-at", ("k1", "c4")) in p.facts and Atom("color", ("k1", "gold")) in p.facts
    assert p.clauses == ()
    # a clause the problem writes itself is left as written
    p, _ = parse_problem(PROBLEM.replace("(at c1)", "(at c1) (oneof (color k1 gold) (color k1 silver))"), d)
    assert [c.literals for c in p.clauses if c.literals[0].atom.pred == "color"] == [
        (Literal(Atom("color", ("k1", "gold"))), Literal(Atom("color", ("k1", "silver"))))]


BAD_DOMAIN = [
    # an ':observe' beside ':sensing' would be dropped: refused instead
    ("    :sensing (:variable (coin-col ?k))", "    :observe (holding ?k)\n    :sensing (:variable (coin-col ?k))",
     UnsupportedFeatureError, "its ':observe' would be ignored"),
    # a negative model over another atom is no complement of the positive one
    ("(not (seen ?k ?b)) (not (coin-at ?k ?b))", "(not (seen ?k ?b)) (not (holding ?k))",
     UnsupportedFeatureError, "sense (coin-at ?k ?b) and (holding ?k)"),
    ("(model-for (coin-seen ?k ?a) (seen ?k ?a)", "(model-for (coin-sen ?k ?a) (seen ?k ?a)",
     PDDLSemanticError, "undeclared observable variable 'coin-sen' (did you mean 'coin-seen'?)"),
    (":sensing (:variable (coin-col ?k))", ":sensing (:variable (coin-color ?k))",
     PDDLSemanticError, "undeclared state variable 'coin-color' (did you mean 'coin-col'?)"),
    ("(forall (?c - col) (color ?k ?c))", "(forall (?c - col) (colour ?k ?c))",
     PDDLSemanticError, "unknown predicate 'colour' (did you mean 'color'?)"),
    ("(forall (?c - col) (color ?k ?c))", "(forall (?c - col) (or (color ?k ?c) (holding ?k)))",
     UnsupportedFeatureError, "a value must be an atom"),
    ("  (:action look", "  (:sensing-model :parameters (?a - cell))\n  (:action look",
     UnsupportedFeatureError, "a domain-level ':sensing-model' section is not supported"),
    ("    :sensing (forall (?k - coin)\n               (model-for", "    :sensing-model (forall (?k - coin)\n               (model-for",
     UnsupportedFeatureError, "sensing model '(model-for ...)' is not supported in ':sensing-model'"),
    ("(:variable robot-pos", "(:state-variable robot-pos", UnsupportedFeatureError, "':state-variable'"),
    ("(model-for (coin-seen ?k ?a) (seen ?k ?a) (coin-at ?k ?a))", "(model-for (coin-seen ?k ?a) (seen ?k ?a))",
     PDDLSyntaxError, "takes three parts"),
]


@pytest.mark.parametrize("old,new,kind,message", BAD_DOMAIN, ids=[m for *_, m in BAD_DOMAIN])
def test_bad_dialect_domain_is_one_clear_error(tmp_path, old, new, kind, message):
    assert old in DOMAIN
    text = DOMAIN.replace(old, new, 1)
    line = next(i for i, ln in enumerate(text.splitlines(), 1) if new.splitlines()[0] in ln)
    path = write(tmp_path, "d.pddl", text)
    with pytest.raises(kind) as exc:
        load_task(path, COINS / "p.pddl")
    assert message in str(exc.value)
    assert str(exc.value).startswith(f"{path}:{line}:") or str(exc.value).startswith(f"{path}:{line + 1}:"), str(exc.value)


def test_bad_dialect_problem_is_one_clear_error(tmp_path):
    d = parse_domain(DOMAIN)
    every = PROBLEM.replace("(not (coin-at k1 c1))", "(not (coin-at k1 c1)) (not (coin-at k1 c2)) "
                            "(not (coin-at k1 c3)) (not (coin-at k1 c4))")
    with pytest.raises(PDDLSemanticError, match=r"p.pddl:4: every value of state variable \(coin-pos k1\) is stated false"):
        parse_problem(every, d, "p.pddl")
    two = PROBLEM.replace("(at c1)", "(at c1) (at c2)")
    with pytest.raises(PDDLSemanticError, match=r"p.pddl:4: state variable \(robot-pos\) has two values true"):
        parse_problem(two, d, "p.pddl")


def test_cli_bad_dialect_input_exits_2_with_one_line(tmp_path):
    bad = write(tmp_path, "d.pddl", DOMAIN.replace("(not (seen ?k ?b)) (not (coin-at ?k ?b))",
                                                   "(not (seen ?k ?b)) (not (holding ?k))"))
    r = subprocess.run([sys.executable, "-m", "bklva.cli", "contingent", bad, COINS / "p.pddl"],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    line = next(i for i, ln in enumerate(DOMAIN.splitlines(), 1) if "(not (seen ?k ?b)) (not (coin-at ?k ?b))" in ln)
    assert len(lines) == 1 and lines[0].startswith(f"bklva: error: {bad}:{line}: action 'move': the models of")


def test_a_condition_over_atoms_actions_change_is_kept_current():
    """LW1 evaluates a model's condition in the state where it senses: the condition's atom is set by
    every action that changes what it depends on (here pick, which takes the coin off its cell)."""
    from bklva.pddl.model import ForallEffect, When

    text = DOMAIN.replace("(model-for (coin-seen ?k ?a) (seen ?k ?a) (coin-at ?k ?a))",
                          "(model-for (coin-seen ?k ?a) (seen ?k ?a) (or (coin-at ?k ?a) (holding ?k)))")
    d = parse_domain(text)
    (cond,) = d.conditions
    assert d.action("look").observe == Atom(cond.pred, tuple(v for v, _ in cond.params))
    assert {v for v, _ in cond.params} == {"?k", "?a"}
    (update,) = [e for e in d.action("pick").effects if isinstance(e, ForallEffect)]
    aux = Atom(cond.pred, tuple(v for v, _ in update.params))
    # set where the regressed condition holds, cleared where it does not: both conditional
    assert [type(e) for e in update.effects] == [When, When]
    assert [e.effects for e in update.effects] == [(Literal(aux, True),), (Literal(aux, False),)]
    assert not any(isinstance(e, ForallEffect) for e in d.action("move").effects)  # move changes neither



LOCK = Path(__file__).parent / "data" / "lw1" / "lock"


def test_a_sensed_formula_gets_an_atom_of_its_own():
    task, _ = load_task(LOCK / "d.pddl", LOCK / "p.pddl", LOCK / "hidden.pddl")
    probe = task.domain.action("probe")
    assert probe.observe == Atom("lw1-probe-1", ("?c",))
    (cond,) = task.domain.conditions
    assert cond.pred == "lw1-probe-1" and cond.params == (("?c", "code"),)
    clauses = {str(c) for c in task.problem.clauses}
    # below k3: k1 or k2, both ways
    assert "(or (not (lw1-probe-1 k3)) (right k1) (right k2))" in clauses
    assert "(or (lw1-probe-1 k3) (not (right k2)))" in clauses
    # nothing lies below k1: the atom is false and known, no clause
    assert not any("(lw1-probe-1 k1)" in c for c in clauses)
    # each hidden world holds the atoms its code makes true
    worlds = [sorted(map(str, w.atoms)) for w in task.problem.hidden]
    assert worlds[1] == ["(lw1-probe-1 k3)", "(lw1-probe-1 k4)", "(right k2)"]
    assert worlds[3] == ["(right k4)"]


def test_sensed_formula_closed_loop_one_attempt_each_world():
    task, _ = load_task(LOCK / "d.pddl", LOCK / "p.pddl", LOCK / "hidden.pddl")
    records = run_contingent(task)
    assert len(records) == 4
    for r, code in zip(records, ("k1", "k2", "k3", "k4")):
        assert r.verified == "ok" and r.solved, (r.world, r.reason)
        tries = [a["action"] for a in r.actions if a["action"].startswith("(try")]
        assert tries == [f"(try {code})"]
    # worlds sampled from the clauses (no hidden file) are consistent with them too
    task, _ = load_task(LOCK / "d.pddl", LOCK / "p.pddl")
    assert all(r.solved and r.verified == "ok" for r in run_contingent(task, runs=3, seed=2))


def _nested_lock(tmp_path):
    text = (LOCK / "d.pddl").read_text().replace(
        "(exists (?d - code) (and (right ?d) (below ?d ?c)))",
        "(exists (?d - code) (and (right ?d) (below ?d ?c) (not (right ?c))))")
    return write(tmp_path, "d.pddl", text)


def test_sensed_formula_of_nested_and_or_over_few_atoms_gets_prime_clauses(tmp_path):
    task, _ = load_task(_nested_lock(tmp_path), LOCK / "p.pddl", LOCK / "hidden.pddl")
    assert not any(a.pred.startswith("lw1-part-") for a, _ in task.problem.derived)
    records = run_contingent(task)
    assert [r.solved and r.verified == "ok" for r in records] == [True] * 4


def test_sensed_formula_over_many_atoms_is_tied_through_parts(tmp_path, monkeypatch):
    monkeypatch.setattr(lw1, "PRIME_ATOMS", 1)  # every condition here reads more atoms than that
    task, _ = load_task(_nested_lock(tmp_path), LOCK / "p.pddl", LOCK / "hidden.pddl")
    assert any(a.pred.startswith("lw1-part-") for a, _ in task.problem.derived)
    records = run_contingent(task)
    assert [r.solved and r.verified == "ok" for r in records] == [True] * 4


LINE = Path(__file__).parent / "data" / "lw1" / "line"


def test_counting_conditions_are_prime_clauses_over_the_cells_they_count():
    task, _ = load_task(LINE / "d.pddl", LINE / "p.pddl", LINE / "h.pddl")
    p = task.problem
    assert not any(a.pred.startswith("lw1-part-") for a, _ in p.derived)
    clauses = {str(c) for c in p.clauses}
    # c3 inner sees exactly one mine of c2, c4: at most one, at least one, and the converse
    one = next(c.pred for c in task.domain.conditions
               if f"(or (not ({c.pred} c3)) (not (mine c2)) (not (mine c4)))" in clauses)
    assert f"(or (not ({one} c3)) (mine c2) (mine c4))" in clauses
    assert f"(or ({one} c3) (not (mine c2)) (mine c4))" in clauses
    assert f"(or ({one} c3) (mine c2) (not (mine c4)))" in clauses
    # each atom is exactly its condition, in every assignment of the mines
    mines = [Atom("mine", (c,)) for c in ("c2", "c3", "c4", "c5")]
    defined = {a for a, _ in p.derived}
    for bits in range(16):
        world = {m for i, m in enumerate(mines) if bits >> i & 1}
        world |= {a for a, v in p.derived if lw1._evaluate(v, world)}
        assert all(any((l.atom in world) == l.positive for l in c.literals) for c in p.clauses
                   if {l.atom for l in c.literals} & defined)
        for a in defined:  # flipping a defined atom breaks a clause
            flipped = world ^ {a}
            assert not all(any((l.atom in flipped) == l.positive for l in c.literals) for c in p.clauses)


def test_a_condition_gets_atoms_only_where_its_sensing_action_applies():
    """open-inner senses at inner cells only: its conditions get no atom at the edges, where the
    static precondition (inner ?c) is false (nothing could ever observe one there)."""
    task, _ = load_task(LINE / "d.pddl", LINE / "p.pddl", LINE / "h.pddl")
    atoms = task.problem.uncertain_atoms()
    cells = {}
    for a in atoms:
        if a.pred.startswith("lw1-"):
            cells.setdefault(a.pred, set()).add(a.args[0])
    observers = {}
    for act in task.domain.actions:
        if act.observe is not None:
            observers.setdefault(act.observe.pred, set()).add(act.name.split("-sense-")[0])
    for pred, where in cells.items():
        allowed = set()
        if "open-inner" in observers[pred]:
            allowed |= {"c2", "c3", "c4"}
        if "open-edge" in observers[pred]:
            allowed |= {"c1", "c5"}
        assert where <= allowed, (pred, where)
    assert any(where == {"c1", "c5"} for where in cells.values())  # open-edge's own condition


def test_counting_conditions_closed_loop():
    task, _ = load_task(LINE / "d.pddl", LINE / "p.pddl", LINE / "h.pddl")
    records = run_contingent(task)
    assert [(r.solved, r.verified) for r in records] == [(True, "ok")] * 2
    assert [r.executed for r in records] == [5, 5]


def test_benchmark_script_follows_lw1s_layout(tmp_path):
    """benchmarks/lw1_files.py --lw1-dir: FAMILY/d*.pddl with FAMILY/PROBLEM/{p*.pddl,h.pddl}, the pair LW1's
    scripts use, LW1's published numbers beside bklva's, and a file bklva cannot read."""
    import shutil

    top = tmp_path / "lw1"
    coins = top / "coins" / "p1"
    coins.mkdir(parents=True)
    shutil.copy(COINS / "d.pddl", top / "coins" / "d.pddl")
    shutil.copy(COINS / "p.pddl", coins / "p.pddl")
    shutil.copy(COINS / "hidden.pddl", coins / "h.pddl")
    # colorballs pairs d2.pddl with p1.pddl: the other files beside them are not read
    balls = top / "colorballs" / "p02-1"
    balls.mkdir(parents=True)
    shutil.copy(LOCK / "d.pddl", top / "colorballs" / "d2.pddl")
    (top / "colorballs" / "d.pddl").write_text("(define (domain broken)")
    shutil.copy(LOCK / "p.pddl", balls / "p1.pddl")
    (balls / "p.pddl").write_text("(define (problem broken)")
    (balls / "h.pddl").write_text("(define (problem lock-4) (:hidden (right k3)) (:hidden (right k1)))\n")
    # the line of cells: its second world (mines at c2 and c3) leaves c3 to c5 unknowable
    line = top / "line" / "p5"
    line.mkdir(parents=True)
    shutil.copy(LINE / "d.pddl", top / "line" / "d.pddl")
    shutil.copy(LINE / "p.pddl", line / "p.pddl")
    (line / "h.pddl").write_text("(define (problem line-5-hidden) (:hidden (mine c5)) (:hidden (mine c2) (mine c3)))\n")
    bad = top / "bad" / "p1"
    shutil.copytree(coins, bad)
    (top / "bad" / "d.pddl").write_text(DOMAIN.replace("(:variable robot-pos", "(:state-variable robot-pos"))
    (top / "results").mkdir()
    (top / "results" / "lw1-published.csv").write_text(
        "folder,family,domain.file,problem,planner,plan.size\n"
        + "".join(f"x,coins,d.pddl,p1,ff,{n}\n" for n in (4, 5, 6, -1))
        + "x,colorballs,d2.pddl,p02-1,ff,1\n")
    out, js = tmp_path / "page.md", tmp_path / "page.json"
    root = Path(__file__).parent.parent
    r = subprocess.run([sys.executable, "benchmarks/lw1_files.py", "--lw1-dir", top, "--out", out, "--json", js],
                       capture_output=True, text=True, cwd=root)
    assert r.returncode == 1, r.stderr  # the file it cannot read
    assert "Traceback" not in r.stderr
    page = out.read_text()
    doc = json.loads(js.read_text())
    rows = {x["name"]: x for x in doc["rows"]}
    assert rows["coins/p1"]["lw1"] == {"runs": 4, "solved": 3, "mean_actions": 5.0}
    assert rows["coins/p1"]["solved"] == 4 and rows["coins/p1"]["worlds"] == "4 hidden"
    assert (rows["colorballs/p02-1"]["domain"], rows["colorballs/p02-1"]["problem"]) == ("d2.pddl", "p1.pddl")
    assert rows["colorballs/p02-1"]["solved"] == 2
    assert rows["coins/p1"]["unsolved"] == [] and [u["world"] for u in rows["line/p5"]["unsolved"]] == [1]
    assert "- line/p5: world 1 (from 0, in `h.pddl`'s order): " in page.split("## Worlds not solved")[1]
    assert "| coins/p1 | d.pddl, p.pddl | 4 hidden | 4/4 | 4/4 |" in page
    assert "| 5.00 | 3/4 |" in page
    # bklva takes more actions than LW1's (made-up) 1 on the lock: the page says so
    assert "- colorballs/p02-1:" in page.split("## Where bklva takes more actions than LW1")[1]
    assert "| bad/p1 | d.pddl, p.pddl | - | not read |" in page
    line = next(i for i, ln in enumerate((top / "bad" / "d.pddl").read_text().splitlines(), 1) if ":state-variable" in ln)
    sys.path.insert(0, str(root / "benchmarks"))
    from _page import shown_path

    assert f"- bad/p1: {shown_path(top / 'bad' / 'd.pddl')}:{line}: ':state-variable'" in page
    assert "bonetblai/cp2fsc-and-replanner" in page and doc["revision"]


def test_an_empty_list_where_an_atom_belongs_is_an_error_not_a_crash(tmp_path):
    text = (LOCK / "d.pddl").read_text().replace("(when (right ?c) (open))", "(when (right ?c) ())")
    with pytest.raises(PDDLSyntaxError, match=r"d.pddl:20: expected an atom, found '\(\)'"):
        parse_domain(text, "d.pddl")


SMELL = Path(__file__).parent / "data" / "lw1" / "smell"
GATES = Path(__file__).parent / "data" / "lw1" / "gates"


def test_sensing_model_when_over_an_observable_atom():
    """':sensing-model' with (when C (stench ?i)) under forall: the stench tells whether some C holds."""
    task, _ = load_task(SMELL / "d.pddl", SMELL / "p.pddl", SMELL / "hidden.pddl")
    smell = task.domain.action("smell")
    assert smell.params == (("?i", "cell"),) and smell.observe == Atom("lw1-smell-1", ("?i",))
    (cond,) = task.domain.conditions
    assert str(cond.condition.body.args[1]) == "(monster-at ?p)"  # (exists (?p) (and (adj ?i ?p) (monster-at ?p)))
    clauses = {str(c) for c in task.problem.clauses}
    assert "(or (not (lw1-smell-1 p11)) (monster-at p12))" in clauses
    records = run_contingent(task)
    assert [r.solved and r.verified == "ok" for r in records] == [True, True]
    # one sniff at the start tells which way is safe
    assert [(r.actions[0]["action"], r.actions[0]["value"]) for r in records] == [("(smell p11)", True),
                                                                                ("(smell p11)", False)]


def test_sensing_model_when_over_a_state_atom_and_limited_variable_values():
    """(when (adj ?i ?j) (opened ?j)): where adjacent, the atom is observed; a variable's values under when."""
    task, _ = load_task(GATES / "d.pddl", GATES / "p.pddl", GATES / "hidden.pddl")
    look = task.domain.action("look")
    assert look.observe == Atom("opened", ("?j",)) and look.params == (("?i", "pos"), ("?j", "pos"))
    assert [str(x) for x in look.precondition.args] == ["(at ?i)", "(adj ?i ?j)"]
    # only the cells of column c2 are values of (gate-at c2)
    assert [str(c) for c in task.problem.clauses] == ["(oneof (opened p21) (opened p22))"]
    records = run_contingent(task)
    assert [r.solved and r.verified == "ok" for r in records] == [True, True]


DIAGNOSE = Path(__file__).parent / "data" / "lw1" / "diagnose"


def test_an_action_senses_all_its_models_at_once():
    """LW1 senses every model of an action in one execution, and a move senses where it lands."""
    task, _ = coins()
    groups = {s: (o, n) for s, o, n in task.domain.sensing_groups}
    # the move and its sensing share the move's two arguments; look senses every coin at once
    assert groups["move"] == ("move", 2) and groups["move-sense-coin-at"] == ("move", 2)
    assert groups["look"] == ("look", 1) and groups["check-color"] == ("check-color", 1)
    assert "pick" not in groups  # an action without sensing senses nothing

    dtask, _ = load_task(DIAGNOSE / "d.pddl", DIAGNOSE / "p.pddl", DIAGNOSE / "hidden.pddl")
    records = run_contingent(dtask)
    assert len(records) == 5
    for r in records:
        assert r.solved and r.verified == "ok", (r.world, r.reason, r.verified)
        # one reading of the panel tells the faulty part through the code table: read, replace
        assert r.executed == 2 and r.sensing == 1, r.actions
        paid = [a for a in r.actions if not a.get("free")]
        assert paid[0]["action"].startswith("(read-panel") and paid[1]["action"].startswith("(replace")
        # what the reading also showed is in the record (and was checked by the replay), at no cost
        assert all(a["action"].startswith("(read-panel") for a in r.actions if a.get("free"))
    assert any(a.get("free") for r in records for a in r.actions)


def test_without_sensing_together_the_panel_is_read_code_by_code():
    """The same files with each model sensed by an action of its own (CLG's one atom per action)."""
    from dataclasses import replace
    dtask, _ = load_task(DIAGNOSE / "d.pddl", DIAGNOSE / "p.pddl", DIAGNOSE / "hidden.pddl")
    apart = replace(dtask, domain=replace(dtask.domain, sensing_groups=()))
    records = run_contingent(apart)
    assert all(r.solved for r in records)
    assert max(r.executed for r in records) > 2
    assert not any(a.get("free") for r in records for a in r.actions)


def test_hidden_causes_benchmark_writes_its_page(tmp_path):
    out, js = tmp_path / "hc.md", tmp_path / "hc.json"
    script = Path(__file__).parent.parent / "benchmarks" / "hidden_causes.py"
    proc = subprocess.run([sys.executable, str(script), "--sizes", "3,6", "--runs", "4", "--out", str(out),
                           "--json", str(js)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(js.read_text())
    sizes = {r["size"]: r["modes"] for r in doc["results"]}
    assert sizes[3]["together"]["runs"] == 3 and sizes[6]["together"]["runs"] == 4
    assert all(max(m["together"]["actions"]) == 2 for m in sizes.values())
    assert max(sizes[6]["apart"]["actions"]) > 2
    assert "About 2 actions per run at every size: met" in out.read_text()


CORRIDOR = Path(__file__).parent / "data" / "lw1" / "layout" / "corridor"


def corridor():
    return load_task(CORRIDOR / "d.pddl", CORRIDOR / "p4" / "p.pddl", CORRIDOR / "p4" / "h.pddl")


def test_lw1_features_read_with_lw1_meaning():
    """such-that, a binary variable, :default-sensing, :var-group and problem :constants."""
    task, warnings = corridor()
    assert warnings == []
    p = task.problem
    assert set(p.objects) == {"c1", "c2", "c3", "c4"}  # declared as ':constants' in the problem
    # (trap ?c) exists only where (risky ?c): one value, so the atom is true or false, not a fact
    assert {a for a in p.unknown if a.pred == "trap-at"} == {Atom("trap-at", ("c2",)), Atom("trap-at", ("c3",))}
    # LW1 completes no :init: an atom of a predicate :init says nothing about is unknown, not false
    assert Atom("have-treasure") in p.unknown
    assert not any(a.pred == "trap-at" for a in p.facts)
    assert [str(c) for c in p.clauses if c.kind == "oneof"] == ["(oneof (treasure-at c3) (treasure-at c4))"]
    # the default sensing is every action's: the glint is sensed where a move lands, and by listen and dig
    names = {a.name for a in task.domain.actions}
    assert {"move-sense-lw1-move-1", "listen-sense-lw1-move-1", "dig-sense-lw1-move-1"} <= names
    # listen's forall ... such-that (adj ?a ?b): the filter joins the sensing action's precondition
    listen = task.domain.action("listen-sense-trap-at")
    assert listen.params == (("?a", "cell"), ("?b", "cell"))
    assert "(adj ?a ?b)" in {str(x) for x in listen.precondition.args}


def test_a_sensed_condition_atom_takes_only_the_parameters_it_uses():
    task, _ = corridor()
    (cond,) = task.domain.conditions  # one atom, shared by the models of every action
    assert cond.params == ()  # the glint condition mentions none of move's two parameters
    assert task.domain.action("move-sense-lw1-move-1").observe == Atom(cond.pred, ())


def test_a_binary_variable_stated_false_is_known_false(tmp_path):
    d = parse_domain((CORRIDOR / "d.pddl").read_text())
    text = (CORRIDOR / "p4" / "p.pddl").read_text().replace("(risky c2) (risky c3)", "(risky c2) (risky c3) "
                                                            "(not (trap-at c2))")
    p, _ = parse_problem(text, d)
    assert {a for a in p.unknown if a.pred == "trap-at"} == {Atom("trap-at", ("c3",))}


def test_corridor_closed_loop_with_source_names_in_the_records():
    task, _ = corridor()
    records = run_contingent(task)
    assert [r.solved and r.verified == "ok" for r in records] == [True] * 3
    source = {a.name: a for a in load_task(CORRIDOR / "d.pddl", CORRIDOR / "p4" / "p.pddl")[0].domain.actions}
    for r in records:
        for a in r.actions:
            name, *args = a["action"][1:-1].split()
            # every action named as the source domain writes it: its name and its own arguments
            assert name in ("move", "listen", "dig"), a
            assert len(args) == {"move": 2, "listen": 1, "dig": 1}[name], a
            if "bklva_action" in a:
                assert a["bklva_action"].startswith(f"({name}-sense-")
        # the glint where the robot lands was observed with the move, at no action of its own
        assert any(a.get("free") and a["action"].startswith("(move") for a in r.actions)
    assert source["move"].effects  # the move's own effects, with the update of the glint's atom


def test_cli_warns_when_runs_exceed_the_hidden_worlds(tmp_path):
    r = subprocess.run([sys.executable, "-m", "bklva.cli", "contingent", CORRIDOR / "d.pddl", CORRIDOR / "p4" / "p.pddl",
                        "--hidden", CORRIDOR / "p4" / "h.pddl", "--runs", "1000"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (f"bklva: warning: {CORRIDOR / 'p4' / 'h.pddl'}: --runs 1000 asks for more runs than the 3 hidden world(s) "
            "given; running each hidden world once (3 run(s))") in r.stderr
    assert r.stdout.splitlines()[-1].split()[:2] == ["all", "3/3"]


def test_the_k_translation_knows_a_kept_condition_only_where_it_knows_the_condition():
    """No unconditional 'known false' for the condition's atom (an add would not override it)."""
    from bklva.compile.ktranslate import k_translate

    task, _ = corridor()
    g = ground(task)
    known_false = [x for x in g.fluents if x not in g.facts and x not in g.uncertain]
    kt = k_translate(g, g.facts, known_false)
    (cond,) = task.domain.conditions
    moves = [a for a in kt.actions if a.name.startswith("a_move_")]
    assert moves
    for act in moves:
        for e in act.effects:
            if kt.fluents[e.fluent].endswith(cond.pred) and e.value:
                assert e.condition, (act.name, kt.fluents[e.fluent])


def test_one_condition_under_other_parameter_names_is_one_atom(tmp_path):
    """Two actions sense the same condition, one naming the cell ?c, the other ?e (as wumpus'
    start and move do with ?i and ?j): one atom serves both."""
    text = (LINE / "d.pddl").read_text()
    head, edge = text.split("  (:action open-edge", 1)
    edge, rest = edge.split("  (:action flag", 1)
    renamed = write(tmp_path, "d.pddl", head + "  (:action open-edge" + edge.replace("?c", "?e") + "  (:action flag" + rest)
    same, _ = load_task(LINE / "d.pddl", LINE / "p.pddl", LINE / "h.pddl")
    other, _ = load_task(renamed, LINE / "p.pddl", LINE / "h.pddl")
    assert len(other.domain.conditions) == len(same.domain.conditions) == 4
    assert other.problem.uncertain_atoms() == same.problem.uncertain_atoms()
