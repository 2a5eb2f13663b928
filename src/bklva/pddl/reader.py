"""Read contingent PDDL (domain, problem, hidden worlds) into the typed model.

Understands the dialect of the CLG contingent-planning benchmarks:
``:observe`` sensing actions, initial ``(unknown a)``, ``(oneof ...)`` and
``(or ...)`` clauses, an ``:init`` wrapped in ``(and ...)``, and
``(:hidden ...)`` true worlds inside the problem or in a file of their own.
Every name is checked against the domain; every error carries file and line.
"""

from __future__ import annotations

import re
import stat
from dataclasses import replace
from pathlib import Path

from bklva.errors import BklvaError, PDDLSyntaxError, did_you_mean
from bklva.outputs import read_text
from bklva.pddl import lw1  # LW1's dialect: state variables and sensing models, rewritten into ours
from bklva.pddl.model import (
    OBJECT,
    Action,
    And,
    Atom,
    Clause,
    ContingentTask,
    Domain,
    EffectItem,
    ForallEffect,
    Formula,
    HiddenWorld,
    Literal,
    Problem,
    When,
)
from bklva.pddl.forms import Reader, objects_table, read_atom, read_formula, read_quantified
from bklva.pddl.sexpr import SExpr, SList, Token, parse_sexprs

# A problem with more objects is refused before grounding (see also ground.MAX_GROUND_SIZE).
MAX_OBJECTS = 100_000

SUPPORTED_REQUIREMENTS = {
    ":strips", ":typing", ":negative-preconditions", ":disjunctive-preconditions",
    ":equality", ":existential-preconditions", ":universal-preconditions",
    ":quantified-preconditions", ":conditional-effects", ":adl", ":contingent",
    ":non-deterministic", ":partial-observability",
}


def _define_parts(reader: Reader, text: str, kind: str) -> tuple[str, SList]:
    forms = parse_sexprs(text, reader.path)
    if not forms:
        raise reader.syntax(f"no '(define ({kind} ...) ...)' form found", 1)
    if len(forms) > 1:
        raise reader.syntax("more than one top-level form; expected a single '(define ...)'", forms[1].line)
    form = forms[0]
    if form.head() != "define" or len(form) < 2:
        raise reader.syntax("expected '(define ...)' at the top level", form.line)
    header = reader.slist(form[1], f"'({kind} NAME)'")
    if header.head() != kind or len(header) != 2:
        raise reader.syntax(f"expected '({kind} NAME)' after 'define'", header.line)
    return reader.symbol(header[1], f"a {kind} name"), form


# --------------------------------------------------------------------------- domain


def _types_after_dashes(form: SList) -> list[tuple[str, int]]:
    """Every (type name, line) that follows a '-' anywhere in ``form`` (typed lists only use '-')."""
    out, stack = [], [form]
    while stack:
        node = stack.pop()
        items = node.items
        for a, b in zip(items, items[1:]):
            if isinstance(a, Token) and a.text == "-" and isinstance(b, Token):
                out.append((b.text, b.line))
        stack.extend(x for x in items if isinstance(x, SList))
    return out


def parse_domain(text: str, path: str | None = None, warnings: list[str] | None = None) -> Domain:
    """Parse a domain file's text; ``warnings`` (when given) receives what was read leniently."""
    r = Reader(path)
    has_types = False
    name, form = _define_parts(r, text, "domain")

    lw1_parts = None
    if lw1.is_lw1_domain(form):
        form, lw1_parts = lw1.rewrite_domain(r, form)
    requirements: list[str] = []
    types: dict[str, str] = {}
    constants: dict[str, str] = {}
    predicates: dict[str, tuple[str, ...]] = {}
    action_forms: list[SList] = []
    type_lines: dict[str, int] = {}
    for node in form.items[2:]:
        sec = r.slist(node, "a domain section")
        head = sec.head()
        if head == ":requirements":
            for req in sec.items[1:]:
                req_name = r.symbol(req, "a requirement")
                if req_name not in SUPPORTED_REQUIREMENTS:
                    raise r.unsupported(f"requirement {req_name!r} is not supported", req.line)
                requirements.append(req_name)
        elif head == ":types":
            has_types = True
            for tname, parent, line in r.typed_list(sec.items[1:], variables=False, line=sec.line):
                types[tname] = parent
                type_lines[tname] = line
        elif head == ":constants":
            for cname, ctype, line in r.typed_list(sec.items[1:], variables=False, line=sec.line):
                if cname in constants:
                    first = type_lines[f"object {cname}"]
                    if constants[cname] != ctype:
                        raise r.semantic(f"constant {cname!r} is declared twice with different types, "
                                         f"{constants[cname]!r} (line {first}) and {ctype!r}", line)
                    if warnings is not None:
                        warnings.append(f"{path or 'domain'}:{line}: constant {cname!r} is declared twice "
                                        f"(also on line {first}); read once")
                    continue
                constants[cname] = ctype
                type_lines[f"object {cname}"] = line
        elif head == ":predicates":
            for p in sec.items[1:]:
                pl = r.slist(p, "a predicate declaration")
                pname = r.symbol(pl[0], "a predicate name") if len(pl) else None
                if pname is None:
                    raise r.syntax("empty predicate declaration", pl.line)
                if pname in predicates:
                    raise r.semantic(f"predicate {pname!r} declared twice", pl.line)
                args = r.typed_list(pl.items[1:], variables=True, line=pl.line)
                predicates[pname] = tuple(t for _, t, _ in args)
        elif head == ":action":
            action_forms.append(sec)
        elif head in (":functions", ":derived", ":durative-action", ":constraints"):
            raise r.unsupported(f"domain section {head!r} is not supported", sec.line)
        else:
            raise r.syntax(f"unknown domain section {head!r}", sec.line)

    if not has_types:
        # Domains found in the wild type their constants and parameters without a ':types'
        # section; each such type is read as declared, directly under object, and said so.
        for tname, line in sorted(_types_after_dashes(form), key=lambda x: x[1]):
            if tname != OBJECT and tname not in types:
                types[tname] = OBJECT
                type_lines[tname] = line
                if warnings is not None:
                    warnings.append(f"{path or 'domain'}:{line}: type {tname!r} is used but the domain has no "
                                    "':types' section; read as a type under object")
    # Types: every parent must be declared (or be object); no cycles.
    for tname, parent in types.items():
        if parent != OBJECT and parent not in types:
            raise r.semantic(f"type {tname!r} has undeclared parent type {parent!r}" + did_you_mean(parent, types), type_lines.get(tname))
    _no_type_cycle(r, types, type_lines)
    declared_types = set(types) | {OBJECT}
    for cname, ctype in constants.items():
        if ctype not in declared_types:
            raise r.semantic(f"constant {cname!r} has unknown type {ctype!r}" + did_you_mean(ctype, declared_types), type_lines.get(f"object {cname}"))
    for pname, ptypes in predicates.items():
        for t in ptypes:
            if t not in declared_types:
                raise r.semantic(f"predicate {pname!r} uses unknown type {t!r}" + did_you_mean(t, declared_types), None)

    domain = Domain(name, tuple(requirements), types, constants, predicates, (), path)
    actions = []
    seen = set()
    for sec in action_forms:
        action = _parse_action(r, sec, domain)
        if action.name in seen:
            raise r.semantic(f"action {action.name!r} defined twice", sec.line)
        seen.add(action.name)
        actions.append(action)
    domain = replace(domain, actions=tuple(actions))
    if lw1_parts is not None:
        domain = lw1.finish_domain(r, lw1_parts, domain)
    return domain


def _no_type_cycle(r: Reader, types: dict[str, str], type_lines: dict[str, int]) -> None:
    for tname in types:
        seen_types, t = [tname], types[tname]
        while t != OBJECT and t in types:
            if t in seen_types:
                cycle = " - ".join(seen_types[seen_types.index(t):] + [t])
                raise r.semantic(f"the type hierarchy has a cycle ({cycle}): a type cannot be its own ancestor",
                                 type_lines.get(tname))
            seen_types.append(t)
            t = types[t]


def _once(r: Reader, first_line: int | None, sec: SList) -> None:
    """Refuse a second ':init' or ':goal' (the second would silently replace the first)."""
    if first_line is not None:
        raise r.syntax(f"a second '{sec.head()}' section (the first is on line {first_line}); a problem has one",
                       sec.line)


def _parse_action(r: Reader, sec: SList, domain: Domain) -> Action:
    if len(sec) < 2:
        raise r.syntax("':action' without a name", sec.line)
    name = r.symbol(sec[1], "an action name")
    fields: dict[str, SExpr] = {}
    items = sec.items[2:]
    i = 0
    while i < len(items):
        key = items[i]
        if isinstance(key, SList):
            raise r.syntax(f"action {name!r}: expected a keyword (':parameters', ':precondition', ':effect', "
                           "':observe'), found a parenthesised list", key.line)
        k = key.text
        if k not in (":parameters", ":precondition", ":effect", ":observe"):
            raise r.syntax(f"action {name!r}: unknown keyword {k!r}", key.line)
        if k in fields:
            raise r.syntax(f"action {name!r}: {k} given twice", key.line)
        values = []
        i += 1
        while i < len(items) and isinstance(items[i], SList):
            values.append(items[i])
            i += 1
        if not values and i < len(items) and not items[i].text.startswith(":"):
            values.append(items[i])  # a bare symbol: refused below with what was expected
            i += 1
        if not values:
            raise r.syntax(f"action {name!r}: {k} needs a value", key.line)
        if len(values) > 1:
            if k == ":observe":
                raise r.unsupported(
                    f"action {name!r}: ':observe' lists {len(values)} atoms; bklva senses one atom per action: "
                    "write one sensing action per atom", key.line)
            raise r.syntax(f"action {name!r}: {k} takes one value, found {len(values)}", key.line)
        fields[k] = values[0]
    params: tuple[tuple[str, str], ...] = ()
    if ":parameters" in fields:
        plist = r.slist(fields[":parameters"], "the parameter list")
        triples = r.typed_list(plist.items, variables=True, line=plist.line)
        declared = set(domain.types) | {OBJECT}
        for v, t, line in triples:
            if t not in declared:
                raise r.semantic(f"action {name!r}: parameter {v} has unknown type {t!r}" + did_you_mean(t, declared), line)
        params = tuple((v, t) for v, t, _ in triples)
        if len({v for v, _ in params}) != len(params):
            raise r.semantic(f"action {name!r}: a parameter name is repeated", plist.line)
    scope = dict(params)
    pre: Formula = And(())
    if ":precondition" in fields:
        pre = read_formula(r, fields[":precondition"], domain, scope, {})
    effects: tuple[EffectItem, ...] = ()
    if ":effect" in fields:
        effects = _effects(r, fields[":effect"], domain, scope)
    observe = None
    if ":observe" in fields:
        obs = fields[":observe"]
        f = read_formula(r, obs, domain, scope, {})
        if not isinstance(f, Atom):
            raise r.unsupported(f"action {name!r}: ':observe' must name a single atom", obs.line)
        if f.pred == "=":
            raise r.unsupported(f"action {name!r}: observing equality is meaningless", obs.line)
        observe = f
        if effects:
            raise r.unsupported(
                f"action {name!r}: an action with both ':effect' and ':observe' is not supported; split it into an acting and a sensing action",
                sec.line,
            )
    return Action(name, params, pre, effects, observe, sec.line)


def _effects(r: Reader, node: SExpr, domain: Domain, scope: dict[str, str]) -> tuple[EffectItem, ...]:
    node = r.slist(node, "an effect")
    head = node.head()
    objects = objects_table(domain, {})
    if head == "and":
        out: list[EffectItem] = []
        for x in node.items[1:]:
            out.extend(_effects(r, x, domain, scope))
        return tuple(out)
    if head == "not":
        if len(node) != 2:
            raise r.syntax("'not' takes exactly one atom", node.line)
        inner = r.slist(node[1], "an atom")
        return (Literal(read_atom(r, inner, domain, scope, objects), False),)
    if head == "when":
        if len(node) != 3:
            raise r.syntax("'when' takes a condition and an effect", node.line)
        cond = read_formula(r, node[1], domain, scope, objects)
        return (When(cond, _effects(r, node[2], domain, scope)),)
    if head == "forall":
        if len(node) != 3:
            raise r.syntax("'forall' takes a variable list and an effect", node.line)
        params = read_quantified(r, r.slist(node[1], "the variable list of 'forall'"), domain)
        inner = dict(scope)
        inner.update(params)
        return (ForallEffect(params, _effects(r, node[2], domain, inner)),)
    if head in ("increase", "decrease", "assign", "scale-up", "scale-down"):
        raise r.unsupported(f"numeric effect '{head}' is not supported", node.line)
    if head in ("oneof", "or"):
        raise r.unsupported(f"non-deterministic effect '({head} ...)' is not supported", node.line)
    atom = read_atom(r, node, domain, scope, objects)
    if atom.pred == "=":
        raise r.semantic("equality cannot be an effect", node.line)
    return (Literal(atom, True),)


# --------------------------------------------------------------------------- problem


_OBJECTS_SECTION = re.compile(r"\(\s*:objects\b", re.IGNORECASE)
_WORD_OR_COMMENT = re.compile(r";[^\n]*|[^\s();]+")


def _too_many_objects(r: Reader, text: str) -> None:
    """Refuse a problem of more than MAX_OBJECTS objects before reading the whole file into forms
    (a 5-million-object file takes a regular expression a second, the full reader a minute)."""
    for m in _OBJECTS_SECTION.finditer(text):
        end = text.find(")", m.end())  # an object list holds no parentheses
        end = len(text) if end < 0 else end
        words = [w for w in _WORD_OR_COMMENT.findall(text, m.end(), end) if not w.startswith(";")]
        names = len(words) - 2 * words.count("-")  # 'a b - t': the dash and the type are no objects
        if names > MAX_OBJECTS:
            line = text.count("\n", 0, m.start()) + 1
            raise r.unsupported(f"the problem declares more than {MAX_OBJECTS:,} objects; bklva grounds every "
                                f"action over them and reads at most {MAX_OBJECTS:,}", line)


def parse_problem(text: str, domain: Domain, path: str | None = None) -> tuple[Problem, list[str]]:
    """Parse a problem file's text against ``domain``; returns the problem and warnings."""
    r = Reader(path)
    _too_many_objects(r, text)
    warnings: list[str] = []
    name, form = _define_parts(r, text, "problem")
    domain_name = None
    objects: dict[str, str] = {}
    init_node: SList | None = None
    goal_node: SExpr | None = None
    goal_line: int | None = None
    hidden_nodes: list[SList] = []
    object_lines: dict[str, int] = {}
    declared_types = set(domain.types) | {OBJECT}
    for node in form.items[2:]:
        sec = r.slist(node, "a problem section")
        head = sec.head()
        if head == ":domain":
            domain_name = r.symbol(sec[1], "a domain name") if len(sec) == 2 else None
            if domain_name is None:
                raise r.syntax("expected '(:domain NAME)'", sec.line)
            if domain_name != domain.name:
                warnings.append(
                    f"{path or 'problem'}:{sec.line}: the problem names domain {domain_name!r} but the domain file defines {domain.name!r}; reading it against {domain.name!r}"
                )
        elif head == ":requirements":
            continue
        elif head == ":objects" or (head == ":constants" and domain.dialect == "lw1"):
            # LW1's problems may declare their objects as ':constants' (its reader takes both)
            if len(objects) + len(sec.items) - 1 > MAX_OBJECTS:
                raise r.unsupported(f"the problem declares more than {MAX_OBJECTS:,} objects; bklva grounds every "
                                    f"action over them and reads at most {MAX_OBJECTS:,}", sec.line)
            for oname, otype, line in r.typed_list(sec.items[1:], variables=False, line=sec.line):
                if otype not in declared_types:
                    raise r.semantic(f"object {oname!r} has unknown type {otype!r}" + did_you_mean(otype, declared_types), line)
                if oname in domain.constants and domain.constants[oname] != otype:
                    raise r.semantic(f"object {oname!r} is also a domain constant of another type", line)
                if oname in objects:
                    if objects[oname] != otype:
                        raise r.semantic(f"object {oname!r} is declared twice with different types, "
                                         f"{objects[oname]!r} (line {object_lines[oname]}) and {otype!r}", line)
                    warnings.append(f"{path or 'problem'}:{line}: object {oname!r} is declared twice "
                                    f"(also on line {object_lines[oname]}); read once")
                    continue
                objects[oname] = otype
                object_lines[oname] = line
        elif head == ":init":
            _once(r, init_node.line if init_node is not None else None, sec)
            init_node = sec
        elif head == ":goal":
            _once(r, goal_line, sec)
            goal_line = sec.line
            if len(sec) != 2:
                raise r.syntax("expected '(:goal FORMULA)'", sec.line)
            goal_node = sec[1]
        elif head == ":hidden":
            hidden_nodes.append(sec)
        elif head == ":metric":
            raise r.unsupported("':metric' is not supported (plans minimise the number of actions)", sec.line)
        else:
            raise r.syntax(f"unknown problem section {head!r}", sec.line)
    if init_node is None:
        raise r.syntax("the problem has no ':init' section", form.line)
    if goal_node is None:
        raise r.syntax("the problem has no ':goal' section", form.line)
    table = objects_table(domain, objects)
    facts: set[Atom] = set()
    negated: set[Atom] = set()
    unknown: set[Atom] = set()
    clauses: list[Clause] = []

    def ground_atom(n: SExpr) -> Atom:
        n = r.slist(n, "an atom")
        atom = read_atom(r, n, domain, {}, table)
        if atom.pred == "=":
            raise r.semantic("equality cannot appear in ':init'", n.line)
        return atom

    def literal(n: SExpr) -> Literal:
        n = r.slist(n, "a literal")
        if n.head() == "not":
            if len(n) != 2:
                raise r.syntax("'not' takes exactly one atom", n.line)
            return Literal(ground_atom(n[1]), False)
        return Literal(ground_atom(n), True)

    def init_item(n: SExpr) -> None:
        n = r.slist(n, "an initial-state element")
        head = n.head()
        if head == "and":
            for x in n.items[1:]:
                init_item(x)
        elif head == "unknown":
            if len(n) != 2:
                raise r.syntax("'unknown' takes exactly one atom", n.line)
            unknown.add(ground_atom(n[1]))
        elif head in ("oneof", "or"):
            lits = tuple(literal(x) for x in n.items[1:])
            if not lits:
                raise r.semantic(f"empty '({head})' clause can never hold", n.line)
            clauses.append(Clause(head, lits, n.line))
        elif head == "not":
            negated.add(literal(n).atom)
        elif head in ("forall", "when", "imply", "exists"):
            raise r.unsupported(f"'({head} ...)' is not supported in ':init'", n.line)
        else:
            facts.add(ground_atom(n))

    for x in init_node.items[1:]:
        init_item(x)
    both = facts & negated
    if both:
        raise r.semantic(f"{min(both)} is stated both true and false in ':init'", init_node.line)
    uncertain = set(unknown)
    for c in clauses:
        uncertain.update(lit.atom for lit in c.literals)
    clash = sorted(uncertain & facts)
    if clash:
        # A fact stated true and also left uncertain is a contradiction in the belief, not a choice we make.
        raise r.semantic(f"{clash[0]} is stated true and also declared uncertain in ':init'", init_node.line)
    clash = sorted(uncertain & negated)
    if clash:
        raise r.semantic(f"{clash[0]} is stated false and also declared uncertain in ':init'", init_node.line)
    goal = read_formula(r, goal_node, domain, {}, table)
    goal_line = goal_node.line
    problem = Problem(
        name, domain_name or domain.name, objects, frozenset(facts), frozenset(unknown), tuple(clauses), goal,
        (), path, goal_line,
    )
    hidden = tuple(_hidden_world(r, h, domain, table) for h in hidden_nodes)
    if domain.variables or domain.conditions:

        problem = lw1.complete_problem(r, problem, domain, table, negated, init_node.line)
        hidden = lw1.complete_hidden(domain, problem, hidden)
    return replace(problem, hidden=hidden), warnings


def _hidden_world(r: Reader, sec: SList, domain: Domain, table: dict[str, str]) -> HiddenWorld:
    atoms = set()
    for x in sec.items[1:]:
        n = r.slist(x, "an atom")
        if n.head() == "and":
            inner = _hidden_world(r, n, domain, table)
            atoms.update(inner.atoms)
            continue
        if n.head() == "not":
            raise r.unsupported("a hidden world lists the atoms that are true; '(not ...)' is not supported there", n.line)
        atoms.add(read_atom(r, n, domain, {}, table))
    return HiddenWorld(frozenset(atoms), r.path, sec.line)


def parse_hidden(text: str, domain: Domain, problem: Problem, path: str | None = None) -> tuple[HiddenWorld, ...]:
    """Parse a file of ``(:hidden ...)`` forms, bare or inside ``(define (problem X) ...)``."""
    r = Reader(path)
    forms = parse_sexprs(text, path)
    table = objects_table(domain, problem.objects)
    nodes: list[SList] = []
    for form in forms:
        if form.head() == "define":
            for node in form.items[2:]:
                sec = r.slist(node, "a '(:hidden ...)' form")
                if sec.head() != ":hidden":
                    raise r.syntax(f"expected only '(:hidden ...)' forms in a hidden-world file, found {sec.head()!r}", sec.line)
                nodes.append(sec)
        elif form.head() == ":hidden":
            nodes.append(form)
        else:
            raise r.syntax(f"expected '(define (problem NAME) (:hidden ...) ...)', found {form.head()!r}", form.line)
    if not nodes:
        raise r.syntax("the file holds no '(:hidden ...)' world", 1)
    hidden = tuple(_hidden_world(r, n, domain, table) for n in nodes)
    if domain.conditions:

        hidden = lw1.complete_hidden(domain, problem, hidden)
    return hidden


def _read(path: str | Path) -> str:
    """A PDDL file's text, read as bklva reads every file (``bklva.outputs.read_text``: a regular
    file only, opened without blocking, so a named pipe is refused at once instead of waiting for
    a writer); every failure one line with the path."""
    try:
        mode = Path(path).stat().st_mode
    except FileNotFoundError:
        raise BklvaError("no such file", path=str(path)) from None
    except OSError as exc:
        raise BklvaError(f"cannot read: {exc.strerror}", path=str(path)) from None
    if stat.S_ISDIR(mode):
        raise BklvaError("is a directory, expected a PDDL file", path=str(path))
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) or stat.S_ISSOCK(mode):
        raise BklvaError("is a device, expected a PDDL file", path=str(path))
    if stat.S_ISFIFO(mode):
        raise BklvaError("is a named pipe, expected a PDDL file", path=str(path))
    try:
        return read_text(path, "the PDDL file")
    except BklvaError as exc:
        if exc.message.startswith("not UTF-8"):
            raise PDDLSyntaxError("not a UTF-8 text file", path=str(path), line=exc.line) from None
        raise


def load_task(
    domain_path: str | Path, problem_path: str | Path, hidden_path: str | Path | None = None
) -> tuple[ContingentTask, list[str]]:
    """Read a domain, a problem and optionally a hidden-world file; returns the task and warnings.

    Hidden worlds from ``hidden_path`` replace any ``(:hidden ...)`` inside the problem.
    """
    domain_warnings: list[str] = []
    domain = parse_domain(_read(domain_path), str(domain_path), domain_warnings)
    problem, warnings = parse_problem(_read(problem_path), domain, str(problem_path))
    warnings[:0] = domain_warnings
    if hidden_path is not None:
        hidden = parse_hidden(_read(hidden_path), domain, problem, str(hidden_path))
        if problem.hidden:
            warnings.append(f"{hidden_path}: replaces the {len(problem.hidden)} hidden world(s) written inside {problem_path}")
        problem = replace(problem, hidden=hidden)
    objects = objects_table(domain, problem.objects)
    return ContingentTask(domain, problem, objects), warnings


def parse_formula(text: str, domain: Domain, objects: dict[str, str], path: str | None = None) -> Formula:
    """Parse one formula (a goal, say) against ``domain`` and the typed ``objects``."""
    r = Reader(path)
    forms = parse_sexprs(text, path)
    if len(forms) != 1:
        raise r.syntax(f"expected exactly one formula, found {len(forms)}", forms[1].line if len(forms) > 1 else 1)
    return read_formula(r, forms[0], domain, {}, objects_table(domain, objects))
