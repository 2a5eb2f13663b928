"""LW1's PDDL dialect, read as a translation into bklva's own model.

The encodings that the LW1 planner reads declare multi-valued state variables
and sensing models instead of ``oneof`` clauses and ``:observe``::

    (:variable (obj-pos ?o - obj) (holding ?o) (forall (?p - pos) (obj-at ?o ?p)))
    (:obs-variable (seen ?o - obj ?p - pos) (obs-at ?o ?p))
    (:action move ... :effect (and (not (at ?i)) (at ?j))
        :sensing (forall (?o - obj)
                   (model-for (seen ?o ?j) (obs-at ?o ?j) (obj-at ?o ?j))
                   (model-for (seen ?o ?j) (not (obs-at ?o ?j)) (not (obj-at ?o ?j)))))

What they become here, so that grounding, the translations, the agent and the
verification see an ordinary contingent task:

- a state variable is its value atoms; in a problem, each ground variable whose
  value ``:init`` does not state gets a ``oneof`` clause over the values that
  ``:init`` does not state false (one such value left: a fact); a variable of one
  value is binary, its atom unknown unless stated (``complete_problem``, and
  docs/lw1.md for the atoms ``:init`` leaves unstated);
- an action's sensing becomes sensing actions of its own, one per observed atom
  schema (bklva senses one atom per action): the observation ``(obs-at ?o ?j)``
  defined by the condition ``(obj-at ?o ?j)`` is the sensing action observing
  ``(obj-at ?o ?j)``, its ``forall`` variables added to the parameters (a
  ``such-that`` filter joins its precondition). The model for the negative
  observation is read as the complement of the positive one (as LW1's encodings
  write it). ``(:variable (v ...))`` as a sensing model senses each value atom;
  ``:default-sensing`` models are every action's;
- a condition of more than one literal gets an atom of its own, ``(lw1-ACTION-N args)``,
  over the parameters it mentions (one atom for one condition, whatever the actions name
  those parameters), that the sensing action observes, at the bindings where a sensing
  action can observe it (``_observable``); initial clauses tie each ground one to its
  condition (its prime clauses where it reads at most ``PRIME_ATOMS`` atoms, a nested
  and/or through atoms of its parts beyond), hidden worlds get the ones that hold in them,
  and every action that changes an atom the condition depends on sets it to the condition
  regressed through its effects (LW1 evaluates a model's condition where it senses);
- an action that acts and senses keeps its effects, and its sensing actions are
  applicable where the action leaves the world: the action's precondition
  conjuncts that its effects leave alone, plus its unconditional effects (so the
  agent may sense there later too, not only right after the action). A pure
  sensing action keeps its precondition and, where it senses one schema, its name;
- as in LW1, one execution of an action senses all of its models at once, and an
  action that acts senses on its own: the domain's ``sensing_groups`` tie each
  sensing action to the action it came from (the ground ones whose leading
  arguments are that action's agree), and the agent takes the observations of a
  group as part of the action it executes (``bklva.agent.contingent``), at no
  action of their own;
- the older action form ``:sensing-model`` of ``(when C LITERAL)`` under ``forall``/``and``:
  over an observable variable's atom, the literal tells whether C holds (for some
  value of the quantified variables the literal does not mention), read as the
  condition of a ``model-for``; over a state atom, the atom is observed where C
  holds (C joins the sensing action's precondition). A variable's value
  ``(when C atom)`` is a value only where C holds over what the problem states;
- ``(:hidden ...)`` worlds (one per form, in the problem or a file of their own)
  are bklva's hidden worlds, read by the ordinary reader.

Not read (one error with file and line): domain-level ``:sensing-model`` sections,
``:state-variable``, ``:observe`` beside ``:sensing``, a negative model over another atom
than its positive one. ``:var-group`` (a hint for LW1's approximate inference) is read and
changes nothing: bklva's belief is exact.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache
from itertools import product
from math import prod

from bklva.errors import did_you_mean
from bklva.pddl.model import (
    And,
    Atom,
    Clause,
    Domain,
    Exists,
    Forall,
    ForallEffect,
    HiddenWorld,
    Imply,
    Literal,
    Not,
    Or,
    Problem,
    SensedCondition,
    StateVariable,
    When,
    subformulas,
)
from bklva.pddl.forms import objects_table, read_atom, read_formula, read_quantified
from bklva.pddl.sexpr import SExpr, SList, Token

_DIALECT_SECTIONS = {":variable", ":obs-variable", ":default-sensing", ":default-sensing-model", ":var-group"}
_REFUSED_SECTIONS = {
    ":state-variable": "':state-variable' (an older form of LW1's ':variable') is not supported; write ':variable'",
    ":sensing-model": "a domain-level ':sensing-model' section is not supported; give each action its ':sensing'",
}
SUCH_THAT = "such-that"
_LOGIC = {"and", "or", "not", "imply", "exists", "forall", "when"}


def is_lw1_domain(form: SList) -> bool:
    """Whether a ``(define (domain ...) ...)`` form uses LW1's dialect (variables or sensing models)."""
    for node in form.items[2:]:
        if not isinstance(node, SList):
            continue
        head = node.head()
        if head in _DIALECT_SECTIONS or head in _REFUSED_SECTIONS:
            return True
        if head == ":action" and any(isinstance(x, Token) and x.text in (":sensing", ":sensing-model")
                                     for x in node.items):
            return True
    return False


def _render(node: SExpr) -> str:
    if isinstance(node, Token):
        return node.text
    return "(" + " ".join(_render(x) for x in node.items) + ")"


def _subst(node: SExpr, binding: dict[str, str]) -> SExpr:
    if isinstance(node, Token):
        return Token(binding.get(node.text, node.text), node.line)
    return SList(tuple(_subst(x, binding) for x in node.items), node.line)


def _tok(text: str, line: int) -> Token:
    return Token(text, line)


def _variable_name(r, sec: SList, what: str) -> tuple[str, tuple[SExpr, ...]]:
    """A variable's name and its parameter items: ``name`` or ``(name ?x - t ...)``."""
    if len(sec) < 2:
        raise r.syntax(f"'{sec.head()}' without a name", sec.line)
    header = sec[1]
    if isinstance(header, Token):
        return header.text, ()
    if not header.items or not isinstance(header.items[0], Token):
        raise r.syntax(f"expected the {what}'s name", header.line)
    return header.items[0].text, header.items[1:]


def _variable_parts(r, sec: SList) -> tuple[SExpr | None, tuple[SExpr, ...]]:
    """A variable's ``such-that`` condition (None if none) and its value forms:
    ``(:variable HEADER [such-that CONDITION] VALUE...)``."""
    rest = sec.items[2:]
    if rest and isinstance(rest[0], Token) and rest[0].text == SUCH_THAT:
        if len(rest) < 2:
            raise r.syntax("'such-that' takes a condition", rest[0].line)
        return rest[1], rest[2:]
    return None, rest


def rewrite_domain(r, form: SList) -> tuple[SList, list[SList]]:
    """The domain form with its variables taken out and its sensing turned into ``:observe`` actions.

    Returns the rewritten form (for the ordinary reader) and the ``:variable`` sections."""
    items: list[SExpr] = list(form.items[:2])
    variables: list[SList] = []
    obs_vars: dict[str, int] = {}
    obs_preds: set[str] = set()  # the predicates of observable variables' values
    actions: list[SList] = []
    default_sensing: list[SList] = []
    for node in form.items[2:]:
        if not isinstance(node, SList):
            items.append(node)  # refused by the ordinary reader, with its line
            continue
        head = node.head()
        if head in (":default-sensing", ":default-sensing-model"):
            # an abbreviation (LW1's own encodings say so): the same sensing written at every action
            if len(node) < 2:
                raise r.syntax(f"'{head}' needs a sensing model", node.line)
            default_sensing.extend(r.slist(x, "a sensing model") for x in node.items[1:])
        elif head == ":var-group":
            # LW1's inference tracks a group's variables jointly (a precision hint for its
            # approximate belief); bklva's belief is exact, so a group changes nothing.
            _variable_name(r, node, "variable group")
            if len(node) < 3:
                raise r.syntax("':var-group' names a group and its state variables", node.line)
        elif head == ":variable":
            _variable_name(r, node, "variable")
            variables.append(node)
        elif head == ":obs-variable":
            name, _ = _variable_name(r, node, "observable variable")
            obs_vars[name] = node.line
            for value in _variable_parts(r, node)[1]:
                obs_preds |= _value_heads(value)
        elif head in _REFUSED_SECTIONS:
            raise r.unsupported(_REFUSED_SECTIONS[head], node.line)
        elif head == ":requirements":
            # ':translation' names how LW1 itself compiles the file; nothing for bklva to do.
            items.append(SList(tuple(x for x in node.items if not (isinstance(x, Token) and x.text == ":translation")),
                               node.line))
        elif head == ":action":
            actions.append(node)
        else:
            items.append(node)
    var_decls = {}
    for sec in variables:
        name, _ = _variable_name(r, sec, "variable")
        var_decls[name] = sec
    conditions: list[tuple[str, SList, SExpr, int, str, SExpr | None]] = []
    groups: list[tuple[str, str, int]] = []
    for sec in actions:
        items.extend(_split_action(r, sec, obs_vars, obs_preds, var_decls, conditions, groups, default_sensing))
    if conditions:
        # the atoms that stand for sensed conditions are predicates of the domain
        declared = tuple(SList((_tok(aux, line), *plist.items), line) for aux, plist, _, line, _, _ in conditions)
        for i, node in enumerate(items):
            if isinstance(node, SList) and node.head() == ":predicates":
                items[i] = SList(node.items + declared, node.line)
                break
        else:
            items.append(SList((_tok(":predicates", form.line), *declared), form.line))
    return SList(tuple(items), form.line), (variables, conditions, tuple(groups))


def finish_domain(r, parts, domain: Domain) -> Domain:
    """The domain with its state variables and sensed conditions, checked against it."""

    variables, conditions, groups = parts
    conds, actions = _read_conditions(r, conditions, domain)
    return replace(domain, actions=actions, variables=read_variables(r, variables, domain),
                   conditions=conds, sensing_groups=groups, dialect="lw1")


def _effect_predicates(effects) -> set[str]:
    out = set()
    for e in effects:
        if isinstance(e, Literal):
            out.add(e.atom.pred)
        elif isinstance(e, (When, ForallEffect)):
            out |= _effect_predicates(e.effects)
    return out


def _read_conditions(r, conditions, domain: Domain) -> tuple[tuple[SensedCondition, ...], tuple]:
    """The sensed conditions, and the actions with the effects that keep each condition's atom
    equal to its condition where they change atoms it depends on (LW1 evaluates a sensing
    model's condition in the state where it senses)."""
    out = []
    for aux, plist, cond, line, action, neg in conditions:
        params = read_quantified(r, plist, domain)
        f = read_formula(r, cond, domain, dict(params), objects_table(domain, {}))
        nf = None if neg is None else read_formula(r, neg, domain, dict(params), objects_table(domain, {}))
        out.append(SensedCondition(aux, params, f, line, nf))
    actions = []
    for a in domain.actions:
        changed = _effect_predicates(a.effects)
        extra = []
        for c in out:
            if {x.pred for x in subformulas(c.condition) if isinstance(x, Atom)} & changed:
                extra.append(_update_effect(c, a))
        actions.append(replace(a, effects=a.effects + tuple(extra)) if extra else a)
    return tuple(out), tuple(actions)


class _Fresh:
    """Variable names no domain uses (a domain's own start with a letter after '?')."""

    def __init__(self):
        self.n = 0

    def __call__(self) -> str:
        self.n += 1
        return f"?-lw1-{self.n}"


def _update_effect(c: SensedCondition, action) -> ForallEffect:
    """``(forall (X) (and (when R (aux X)) (when (not R) (not (aux X)))))``, R the condition regressed
    through the action's effects (what it is in the state the action leads to, over the state it
    starts in). Both sides are conditional, not a delete the add overrides: the K-translation then
    knows the atom exactly where it knows R (an unconditional delete would make it known false)."""
    fresh = _Fresh()
    names = {v: fresh() for v, _ in c.params}
    params = tuple((names[v], t) for v, t in c.params)
    paths = list(_effect_paths(action.effects, (), ()))
    regressed = _regress(_rename_bound(_subst_formula(c.condition, names), fresh), paths, fresh)
    # where the file gives the negative model's condition, the atom turns false where that holds
    # (LW1's own reading of the negative observation, and a formula no larger than the positive one)
    falsified = (Not(regressed) if c.negation is None
                 else _regress(_rename_bound(_subst_formula(c.negation, names), fresh), paths, fresh))
    aux = Atom(c.pred, tuple(names[v] for v, _ in c.params))
    return ForallEffect(params, (When(regressed, (Literal(aux, True),)), When(falsified, (Literal(aux, False),))))


def _subst_formula(f, b: dict[str, str]):
    if isinstance(f, Atom):
        return f.substitute(b)
    if isinstance(f, Not):
        return Not(_subst_formula(f.arg, b))
    if isinstance(f, (And, Or)):
        return type(f)(tuple(_subst_formula(x, b) for x in f.args))
    if isinstance(f, Imply):
        return Imply(_subst_formula(f.lhs, b), _subst_formula(f.rhs, b))
    inner = {k: v for k, v in b.items() if k not in {n for n, _ in f.params}}
    return type(f)(f.params, _subst_formula(f.body, inner))


def _rename_bound(f, fresh):
    """``f`` with every quantified variable renamed to a fresh one (no capture by what is substituted in)."""
    if isinstance(f, Atom):
        return f
    if isinstance(f, Not):
        return Not(_rename_bound(f.arg, fresh))
    if isinstance(f, (And, Or)):
        return type(f)(tuple(_rename_bound(x, fresh) for x in f.args))
    if isinstance(f, Imply):
        return Imply(_rename_bound(f.lhs, fresh), _rename_bound(f.rhs, fresh))
    names = {v: fresh() for v, _ in f.params}
    return type(f)(tuple((names[v], t) for v, t in f.params), _rename_bound(_subst_formula(f.body, names), fresh))


def _effect_paths(effects, params, conds):
    """``(forall variables, conditions, literal)`` for every literal an effect may set."""
    for e in effects:
        if isinstance(e, Literal):
            yield params, conds, e
        elif isinstance(e, When):
            yield from _effect_paths(e.effects, params, conds + (e.condition,))
        elif isinstance(e, ForallEffect):
            yield from _effect_paths(e.effects, params + e.params, conds)


def _sets(paths, atom: Atom, positive: bool, fresh):
    """The condition (over the state before) under which the effects set ``atom`` to ``positive``."""
    options = []
    for params, conds, lit in paths:
        if lit.positive != positive or lit.atom.pred != atom.pred or len(lit.atom.args) != len(atom.args):
            continue
        rename = {v: fresh() for v, _ in params}
        qparams = [(rename[v], t) for v, t in params]
        bind: dict[str, str] = {}
        eqs = []
        for t, u in zip(atom.args, lit.atom.args):
            u = rename.get(u, u)
            if u in bind:
                u = bind[u]
            if any(u == q for q, _ in qparams) and u not in bind:
                bind[u] = t  # the effect's forall variable takes the atom's argument
            elif u != t:
                eqs.append(Atom("=", (t, u)))
        body = And(tuple(eqs) + tuple(_subst_formula(_subst_formula(c, rename), bind) for c in conds))
        left = tuple((q, t) for q, t in qparams if q not in bind)
        options.append(Exists(left, body) if left else body)
    return Or(tuple(options))


def _regress(f, paths, fresh):
    if isinstance(f, Atom):
        if f.pred == "=" or not any(lit.atom.pred == f.pred for _, _, lit in paths):
            return f
        added, deleted = _sets(paths, f, True, fresh), _sets(paths, f, False, fresh)
        kept = And((f, Not(deleted))) if deleted.args else f
        return Or((added, kept)) if added.args else kept
    if isinstance(f, Not):
        return Not(_regress(f.arg, paths, fresh))
    if isinstance(f, (And, Or)):
        return type(f)(tuple(_regress(x, paths, fresh) for x in f.args))
    if isinstance(f, Imply):
        return Imply(_regress(f.lhs, paths, fresh), _regress(f.rhs, paths, fresh))
    return type(f)(f.params, _regress(f.body, paths, fresh))


def _fields(r, sec: SList) -> tuple[list[SExpr], dict[str, SExpr], tuple[Token, list[SList]] | None]:
    """The action's items without ':sensing', its keyword values, and the ':sensing' keyword with its forms."""
    out: list[SExpr] = []
    fields: dict[str, SExpr] = {}
    sensing = None
    items = sec.items
    i = 0
    while i < len(items):
        x = items[i]
        if isinstance(x, Token) and x.text in (":sensing", ":sensing-model") and i >= 2:
            if sensing is not None:
                raise r.syntax(f"'{x.text}' given twice", x.line)
            j = i + 1
            forms = []
            while j < len(items) and isinstance(items[j], SList):
                forms.append(items[j])
                j += 1
            if not forms:
                raise r.syntax(f"'{x.text}' needs a sensing model", x.line)
            sensing = (x, forms)
            i = j
            continue
        if isinstance(x, Token) and x.text.startswith(":") and i + 1 < len(items) and isinstance(items[i + 1], SList):
            fields[x.text] = items[i + 1]
        out.append(x)
        i += 1
    return out, fields, sensing


def _predicates_in(node: SExpr) -> set[str]:
    if isinstance(node, Token):
        return set()
    head = node.head()
    if head in _LOGIC:
        start = 2 if head in ("exists", "forall") else 1
        return set().union(*(_predicates_in(x) for x in node.items[start:])) if len(node) > start else set()
    return {head} if head else set()


def _conjuncts(node: SExpr | None) -> list[SExpr]:
    if node is None:
        return []
    if isinstance(node, SList) and node.head() == "and":
        return [x for y in node.items[1:] for x in _conjuncts(y)]
    return [node]


def _unconditional(effect: SExpr) -> list[SExpr]:
    """The literals an effect sets whatever the state (not under 'when' or 'forall')."""
    out = []
    for x in _conjuncts(effect):
        if isinstance(x, SList) and x.head() not in ("when", "forall"):
            out.append(x)
    return out


def _forall_parts(r, node: SList, what: str) -> tuple[SList, SExpr | None, tuple[SExpr, ...]]:
    """``(forall (VARS) [such-that FILTER] BODY...)``: the variable list, the filter (or None), the bodies."""
    if len(node) < 3:
        raise r.syntax(f"'forall' in {what} takes a variable list and {what}s", node.line)
    vl = r.slist(node[1], "the variable list of 'forall'")
    rest = node.items[2:]
    filt = None
    if isinstance(rest[0], Token) and rest[0].text == SUCH_THAT:
        if len(rest) < 3:
            raise r.syntax(f"'forall ... such-that' takes a condition and then {what}s", rest[0].line)
        filt, rest = rest[1], rest[2:]
    return vl, filt, rest


def _models(r, node: SList, quantified: tuple[SExpr, ...], out: list, filters: tuple[SExpr, ...] = ()) -> None:
    """Collect ``(quantified variables, kind, payload, line, filters)`` from a sensing form; ``filters``
    are the ``such-that`` conditions of the enclosing ``forall`` forms (the bindings the models hold for)."""
    head = node.head()
    if head == "and":
        for x in node.items[1:]:
            _models(r, r.slist(x, "a sensing model"), quantified, out, filters)
    elif head == "forall":
        vl, filt, bodies = _forall_parts(r, node, "a sensing model")
        for x in bodies:
            _models(r, r.slist(x, "a sensing model"), quantified + vl.items, out,
                    filters + (() if filt is None else (filt,)))
    elif head in ("model-for", ":model-for"):
        if len(node) != 4:
            raise r.syntax(f"'({head} OBS-VARIABLE OBS-LITERAL CONDITION)' takes three parts, found {len(node) - 1}",
                           node.line)
        out.append((quantified, "model", node, node.line, filters))
    elif head == ":variable":
        if len(node) != 2:
            raise r.syntax("'(:variable (NAME ARGS...))' names one state variable", node.line)
        out.append((quantified, "variable", node[1], node.line, filters))
    else:
        raise r.unsupported(f"sensing form '({head} ...)' is not supported; bklva reads '(model-for ...)', "
                            "'(:variable ...)', 'forall' and 'and' in ':sensing'", node.line)


def _value_heads(node: SExpr) -> set[str]:
    """The predicates of an observable variable's value forms (under forall, when, and)."""
    if not isinstance(node, SList) or node.head() is None:
        return set()
    head = node.head()
    if head in ("forall", "when") and len(node) == 3:
        return _value_heads(node[2])
    if head in ("and", "not"):
        return set().union(*(_value_heads(x) for x in node.items[1:])) if len(node) > 1 else set()
    return {head}


def _when_models(r, node: SList, quantified: tuple[SExpr, ...], out: list) -> None:
    """Collect ``(quantified, "when", (condition, literal), line)`` from a ':sensing-model' form."""
    head = node.head()
    if head == "and":
        for x in node.items[1:]:
            _when_models(r, r.slist(x, "a sensing model"), quantified, out)
    elif head == "forall":
        if len(node) < 3:
            raise r.syntax("'forall' takes a variable list and sensing models", node.line)
        vl = r.slist(node[1], "the variable list of 'forall'")
        for x in node.items[2:]:
            _when_models(r, r.slist(x, "a sensing model"), quantified + vl.items, out)
    elif head == "when":
        if len(node) != 3:
            raise r.syntax("'when' takes a condition and the literals observed", node.line)
        for lit in _conjuncts(r.slist(node[2], "an observed literal")):
            out.append((quantified, "when", (node[1], r.slist(lit, "an observed literal")), node.line, ()))
    elif head is None or head in _LOGIC or head in ("model-for", ":model-for", ":variable"):
        raise r.unsupported(f"sensing model '({head} ...)' is not supported in ':sensing-model'; bklva reads "
                            "'when', 'forall' and 'and' there", node.line)
    else:
        out.append((quantified, "when", (None, node), node.line, ()))


def _split_quantified(r, quantified: tuple[SExpr, ...], atom: SList) -> tuple[tuple[SExpr, ...], tuple[SExpr, ...]]:
    """The quantified variable items the atom mentions (kept as parameters) and the others (existential)."""
    used = {x.text for x in atom.items[1:] if isinstance(x, Token)}
    kept: list[SExpr] = []
    extra: list[SExpr] = []
    for v, t, line in r.typed_list(quantified, variables=True, line=atom.line):
        target = kept if v in used else extra
        target.extend((_tok(v, line), _tok("-", line), _tok(t, line)))
    return tuple(kept), tuple(extra)


def _literal_atom(r, action: str, cond: SExpr) -> SList:
    """The atom a one-literal condition is about."""
    node = r.slist(cond, "a condition")
    if node.head() == "not" and len(node) == 2 and isinstance(node[1], SList) and node[1].head() not in _LOGIC:
        node = node[1]
    if node.head() in _LOGIC or node.head() is None:
        raise r.unsupported(f"action {action!r}: the sensing condition {_render(cond)} is not one literal; bklva "
                            "senses one atom per sensing action, so a model's condition must be an atom or its "
                            "negation", cond.line)
    if node.head() == "=":
        raise r.unsupported(f"action {action!r}: sensing equality is meaningless", cond.line)
    return node


def _is_literal(cond: SExpr) -> bool:
    if isinstance(cond, SList) and cond.head() == "not" and len(cond) == 2:
        cond = cond[1]
    return isinstance(cond, SList) and cond.head() not in _LOGIC and cond.head() is not None


def _param_names(plist: SExpr | None) -> set[str]:
    if not isinstance(plist, SList):
        return set()
    return {x.text for x in plist.items if isinstance(x, Token) and x.text.startswith("?")}


def _split_action(r, sec: SList, obs_vars: dict[str, int], obs_preds: set[str], var_decls: dict[str, SList],
                  conditions: list[tuple[str, SList, SExpr, int, str, SExpr | None]],
                  groups: list[tuple[str, str, int]], default_sensing: list[SList] = ()) -> list[SList]:
    """The action's sensing split into sensing actions (module docstring); ``groups`` hears
    which of them (and the action itself, where it acts) sense together."""
    out, fields, sensing = _fields(r, sec)
    if sensing is not None and ":observe" in fields:
        raise r.unsupported("an action with ':sensing' senses through its sensing models; its ':observe' would be "
                            "ignored: write the observation as a '(model-for ...)' of ':sensing'",
                            fields[":observe"].line)
    if sensing is None and not default_sensing:
        return [sec]
    if len(sec) < 2 or not isinstance(sec[1], Token):
        raise r.syntax("':action' without a name", sec.line)
    name = sec[1].text
    keyword, forms = sensing if sensing is not None else (_tok(":sensing", sec.line), [])
    models: list = []
    for f in forms:
        if keyword.text == ":sensing-model":
            _when_models(r, f, (), models)
        else:
            _models(r, f, (), models)
    for f in default_sensing:
        _models(r, f, (), models)
    unique = _observed_schemas(r, name, models, obs_vars, obs_preds, var_decls)
    effect = fields.get(":effect")
    acts = effect is not None and _conjuncts(effect) != []
    params = fields.get(":parameters")
    pre = fields.get(":precondition")
    if acts:
        touched = set().union(*(_predicates_in(x) for x in _conjuncts(effect)))
        kept = [c for c in _conjuncts(pre) if not (_predicates_in(c) & touched)]
        sense_pre = kept + _unconditional(effect)
    else:
        sense_pre = _conjuncts(pre)
    result = [SList(tuple(out), sec.line)] if acts else []
    own = len([x for x in (params.items if isinstance(params, SList) else ()) if isinstance(x, Token)
               and x.text.startswith("?")])
    if acts:
        groups.append((name, name, own))
    used_names: set[str] = set()
    for quantified, atom, line, cond, extra_pre, neg in unique:
        binding, plist = _sensing_parameters(params, quantified, line)
        if atom is None:
            atom = _condition_atom(name, plist, _subst(cond, binding), line, conditions,
                                   None if neg is None else _subst(neg, binding))
        else:
            atom = _subst(atom, binding)
        if not acts and len(unique) == 1:
            sname = name
        else:
            sname = f"{name}-sense-{atom.head()}"
            k = 2
            while sname in used_names:
                sname = f"{name}-sense-{atom.head()}-{k}"
                k += 1
        used_names.add(sname)
        groups.append((sname, name, own))
        pre_form = SList((_tok("and", line), *sense_pre,
                          *(() if extra_pre is None else (_subst(extra_pre, binding),))), line)
        result.append(SList((
            _tok(":action", line), _tok(sname, line),
            _tok(":parameters", line), plist,
            _tok(":precondition", line), pre_form,
            _tok(":observe", line), atom,
        ), line))
    return result


def _sensing_parameters(params: SExpr | None, quantified: tuple[SExpr, ...], line: int) -> tuple[dict, SList]:
    """The sensing action's parameters: the action's, then the quantified variables of its model
    (renamed where they clash with the action's own); returns the renaming and the list."""
    taken = _param_names(params)
    binding = {}
    for x in quantified:
        if isinstance(x, Token) and x.text.startswith("?") and x.text in taken:
            k = 1
            while f"{x.text}-{k}" in taken:
                k += 1
            binding[x.text] = f"{x.text}-{k}"
    qitems = [_subst(x, binding) for x in quantified]
    return binding, SList(tuple(params.items if isinstance(params, SList) else ()) + tuple(qitems), line)


def _variables_in(node: SExpr) -> set[str]:
    if isinstance(node, Token):
        return {node.text} if node.text.startswith("?") else set()
    return set().union(*(_variables_in(x) for x in node.items)) if node.items else set()


def _typed_subset(plist: SList, keep: set[str]) -> SList:
    """The typed parameter list ``plist`` cut to the variables in ``keep`` (each with its type)."""
    items = list(plist.items)
    out: list[SExpr] = []
    pending: list[SExpr] = []
    i = 0
    while i < len(items):
        x = items[i]
        if isinstance(x, Token) and x.text == "-" and i + 1 < len(items):
            if pending:
                out.extend(pending)
                out.extend((x, items[i + 1]))
            pending = []
            i += 2
            continue
        if isinstance(x, Token) and x.text in keep:
            pending.append(x)
        i += 1
    out.extend(pending)
    return SList(tuple(out), plist.line)


def _condition_atom(name: str, plist: SList, cond: SExpr, line: int, conditions: list,
                    neg: SExpr | None = None) -> SList:
    """The atom that stands for a sensed condition of more than one literal: over the parameters the
    condition mentions only (one atom per ground condition, not per ground action), shared by every
    model that senses the same condition."""
    used = _variables_in(cond) | (_variables_in(neg) if neg is not None else set())
    sub = _typed_subset(plist, used)
    pvars = [x for x in sub.items if isinstance(x, Token) and x.text.startswith("?")]
    key = _condition_key(sub, cond)
    for aux, p, c, _, _, _ in conditions:
        if _condition_key(p, c) == key:
            return SList((_tok(aux, line), *pvars), line)
    aux = f"lw1-{name}-{len(conditions) + 1}"
    conditions.append((aux, sub, cond, line, name, neg))
    return SList((_tok(aux, line), *pvars), line)


def _condition_key(plist: SList, cond: SExpr) -> tuple[str, str]:
    """A condition as text with its parameters named by position: the same condition sensed by
    two actions that name the cell ``?i`` and ``?j`` (wumpus' start and move) is one atom."""
    pvars = [x.text for x in plist.items if isinstance(x, Token) and x.text.startswith("?")]
    names = {v: f"?-{k}" for k, v in enumerate(pvars)}
    return _render(_subst(plist, names)), _render(_subst(cond, names))


def _observed_schemas(r, name: str, models: list, obs_vars, obs_preds, var_decls) -> list[tuple]:
    """``(quantified, atom, line, condition, extra precondition)``, one per distinct observed atom
    schema; the atom is None where the condition is more than one literal."""
    observed: list[tuple] = []
    when_positive: dict[tuple[str, str], list] = {}
    when_negative: dict[tuple[str, str], list] = {}
    positive: dict[tuple[str, str], SList | None] = {}
    where: dict[tuple, int] = {}  # the observed entry of each positive model
    negation: dict[int, SExpr] = {}  # observed entry -> the condition of its negative model
    pending_negative = []
    for quantified, kind, payload, line, filters in models:
        filt = _conjoin(filters, line)
        if kind == "variable":
            for q, a, ln, pre in _variable_values(r, name, payload, var_decls, quantified):
                observed.append((q, a, ln, a, _conjoin([x for x in (filt, pre) if x is not None], ln)))
            continue
        if kind == "when":
            _when_model(r, name, quantified, payload, line, obs_preds, observed, when_positive, when_negative)
            continue
        ref, obs, cond = payload.items[1:]
        ref_name = ref.text if isinstance(ref, Token) else (ref.head() or "")
        if ref_name not in obs_vars:
            raise r.semantic(f"action {name!r}: sensing model for undeclared observable variable {ref_name!r}"
                             + did_you_mean(ref_name, obs_vars), payload.line)
        obs_node = r.slist(obs, "an observation literal")
        key = (_render(SList(quantified, 0)), _render(ref), _render(filt) if filt is not None else "")
        if obs_node.head() == "not":
            pending_negative.append((key, quantified, cond, line, filt))
        else:
            atom = _literal_atom(r, name, cond) if _is_literal(cond) else None
            positive[key] = atom
            where[key] = len(observed)
            observed.append((quantified, atom, line, cond, filt))
    for key, entries in list(when_positive.items()) + [(k, v) for k, v in when_negative.items()
                                                       if k not in when_positive]:
        kept, line = entries[0][0], entries[0][2]
        conds = [c for _, c, _ in entries]
        cond = conds[0] if len(conds) == 1 else SList((_tok("or", line), *conds), line)
        observed.append((kept, _literal_atom(r, name, cond) if _is_literal(cond) else None, line, cond, None))
    for key, quantified, cond, line, filt in pending_negative:
        if key not in positive:  # only the negative model given: it still tells the atom's value
            atom = _literal_atom(r, name, cond) if _is_literal(cond) else None
            positive[key] = atom
            observed.append((quantified, atom, line, cond, filt))
        elif positive[key] is None:
            negation[where[key]] = cond
        elif (_is_literal(cond)
              and _render(_literal_atom(r, name, cond)) != _render(positive[key])):
            # a negative model over another atom than the positive one's is no complement
            raise r.unsupported(f"action {name!r}: the models of {key[1]} sense "
                                f"{_render(positive[key])} and {_render(_literal_atom(r, name, cond))}; bklva reads "
                                "the negative model as the complement of the positive one", cond.line)
    seen, unique = set(), []
    for i, (quantified, atom, line, cond, extra_pre) in enumerate(observed):
        k = (_render(SList(quantified, 0)), _render(atom if atom is not None else cond),
             _render(extra_pre) if extra_pre is not None else "")
        if k not in seen:
            seen.add(k)
            unique.append((quantified, atom, line, cond, extra_pre, negation.get(i)))
    return unique


def _conjoin(parts, line: int) -> SExpr | None:
    parts = [p for p in parts if p is not None]
    if not parts:
        return None
    return parts[0] if len(parts) == 1 else SList((_tok("and", line), *parts), line)


def _when_model(r, name, quantified, payload, line, obs_preds, observed, when_positive, when_negative) -> None:
    cond, lit = payload
    negative = lit.head() == "not"
    atom = r.slist(lit[1], "an atom") if negative else lit
    if atom.head() in _LOGIC or atom.head() is None:
        raise r.unsupported(f"action {name!r}: a sensing model's effect must be literals, found "
                            f"{_render(lit)}", lit.line)
    if atom.head() not in obs_preds:
        # '(when C (p ...))' over a state atom: where C holds, the atom is observed
        observed.append((quantified, atom, line, atom, cond))
        return
    # over an observable atom: its value tells whether C holds (for some value of the
    # variables it does not mention)
    kept, extra = _split_quantified(r, quantified, atom)
    c = cond if cond is not None else SList((_tok("and", line),), line)
    if extra:
        c = SList((_tok("exists", line), SList(extra, line), c), line)
    group = when_negative if negative else when_positive
    group.setdefault((_render(atom), _render(SList(kept, 0))), []).append((kept, c, line))


def _variable_values(r, action: str, ref: SExpr, var_decls: dict[str, SList], quantified):
    """Sensing ``(:variable (v args))``: one observed atom schema per value of the variable."""
    ref = r.slist(ref, "'(NAME ARGS...)' of a state variable")
    vname = ref.head()
    if vname not in var_decls:
        raise r.semantic(f"action {action!r}: senses undeclared state variable {vname!r}"
                         + did_you_mean(vname or "", var_decls), ref.line)
    decl = var_decls[vname]
    _, pitems = _variable_name(r, decl, "variable")
    pnames = [x.text for x in pitems if isinstance(x, Token) and x.text.startswith("?")]
    args = [r.symbol(a, "an argument") for a in ref.items[1:]]
    if len(args) != len(pnames):
        raise r.semantic(f"action {action!r}: state variable {vname!r} takes {len(pnames)} argument(s), "
                         f"found {len(args)}", ref.line)
    binding = dict(zip(pnames, args))
    out = []
    such_that, values = _variable_parts(r, decl)
    if such_that is not None:
        quantified_filter = _subst(such_that, binding)
    else:
        quantified_filter = None
    for value in values:
        value = r.slist(value, "a value atom")
        qitems: tuple[SExpr, ...] = ()
        if value.head() == "forall":
            if len(value) != 3:
                raise r.syntax("'forall' in a variable takes a variable list and one atom", value.line)
            qitems = r.slist(value[1], "the variable list of 'forall'").items
            value = r.slist(value[2], "a value atom")
        filt = None
        if value.head() == "when" and len(value) == 3:
            filt, value = _subst(value[1], binding), r.slist(value[2], "a value atom")
        _value_atom(r, vname, value)
        out.append((tuple(quantified) + qitems, _subst(value, binding), ref.line,
                    _conjoin([x for x in (quantified_filter, filt) if x is not None], ref.line)))
    return out


def _value_atom(r, vname: str, body: SList) -> None:
    if body.head() in _LOGIC or body.head() is None:
        raise r.unsupported(f"state variable {vname!r}: a value must be an atom (or 'forall' over one); "
                            f"'({body.head()} ...)' is not supported", body.line)


def read_variables(r, sections: list[SList], domain: Domain) -> tuple[StateVariable, ...]:
    """The ``:variable`` sections, checked against the domain's types and predicates."""

    constants = objects_table(domain, {})

    out = []
    seen = set()
    for sec in sections:
        name, pitems = _variable_name(r, sec, "variable")
        if name in seen:
            raise r.semantic(f"state variable {name!r} declared twice", sec.line)
        seen.add(name)
        params = read_quantified(r, SList(pitems, sec.line), domain)
        scope = dict(params)
        values, filters = [], []
        such_that, value_forms = _variable_parts(r, sec)
        if not value_forms:
            raise r.semantic(f"state variable {name!r} has no values", sec.line)
        condition = None if such_that is None else read_formula(r, such_that, domain, scope, constants)
        for value in value_forms:
            if isinstance(value, Token):
                raise r.unsupported(f"state variable {name!r}: {value.text!r} is not supported among the values",
                                    value.line)
            qparams: tuple[tuple[str, str], ...] = ()
            body = value
            if value.head() == "forall":
                if len(value) != 3:
                    raise r.syntax("'forall' in a variable takes a variable list and one atom", value.line)
                qparams = read_quantified(r, r.slist(value[1], "the variable list of 'forall'"), domain)
                body = r.slist(value[2], "a value atom")
            inner = dict(scope)
            inner.update(qparams)
            filt = None
            if body.head() == "when" and len(body) == 3:
                # '(when C (p ...))': a value only where C holds (C over what the problem states)
                filt = read_formula(r, body[1], domain, inner, constants)
                body = r.slist(body[2], "a value atom")
            _value_atom(r, name, body)
            atom = read_atom(r, body, domain, inner, constants)
            if atom.pred == "=":
                raise r.semantic(f"state variable {name!r}: equality cannot be a value", body.line)
            values.append((qparams, atom))
            filters.append(filt)
        out.append(StateVariable(name, params, tuple(values), sec.line,
                                 tuple(filters) if any(f is not None for f in filters) else (), condition))
    return tuple(out)


def complete_problem(r, problem: Problem, domain: Domain, table: dict[str, str], negated: set[Atom],
                     init_line: int | None) -> Problem:
    """``problem`` with each ground state variable that ``:init`` leaves open made uncertain.

    As in LW1: a variable whose grounded domain has one value is binary (its atom true or false:
    unknown unless ``:init`` states it); one of more values takes exactly one of those ``:init``
    does not state false (a ``oneof`` clause; a fact when one is left). Atoms that are no value
    of a variable keep the closed-world reading: false unless ``:init`` states them."""

    def objects_of(t: str) -> list[str]:
        return sorted(o for o, ot in table.items() if domain.is_subtype(ot, t))

    facts = set(problem.facts)
    unknown = set(problem.unknown)
    uncertain = problem.uncertain_atoms()
    mentioned = {a.pred for a in facts | negated | uncertain}
    clauses = list(problem.clauses)
    for var in domain.variables:
        names = [v for v, _ in var.params]
        for binding in product(*(objects_of(t) for _, t in var.params)):
            b = dict(zip(names, binding))
            label = "(" + " ".join((var.name, *binding)) + ")"
            if var.condition is not None:
                keep = _ground_value(var.condition, b, facts, uncertain, objects_of)
                if not isinstance(keep, bool):
                    raise r.unsupported(f"state variable {var.name!r}: its 'such-that' condition (line {var.line} of "
                                        f"the domain) depends, for {label}, on atoms the initial state leaves open; "
                                        "bklva reads it over what :init states", init_line)
                if not keep:
                    continue
            values = _ground_values(r, var, b, facts, uncertain, objects_of, init_line)
            if not values or any(v in uncertain for v in values):
                continue  # the problem states this variable's uncertainty itself
            true = [v for v in values if v in facts]
            if len(true) > 1:
                raise r.semantic(f"state variable {label} has two values true in ':init', {true[0]} and {true[1]}",
                                 init_line)
            if true:
                continue
            if len(values) == 1:
                if values[0] not in negated:
                    unknown.add(values[0])  # a binary variable: true or false
                continue
            left = [v for v in values if v not in negated]
            if not left:
                raise r.semantic(f"every value of state variable {label} is stated false in ':init'", init_line)
            if len(left) == 1:
                facts.add(left[0])
            else:
                clauses.append(Clause("oneof", tuple(Literal(v) for v in left), init_line))
    uncertain = set(unknown)
    for c in clauses:
        uncertain.update(lit.atom for lit in c.literals)
    opened = _open_fluents(domain, mentioned, facts, uncertain, objects_of)
    unknown |= opened
    uncertain |= opened
    derived: list = []
    observed = _observable(domain, facts, uncertain, objects_of)
    for cond in domain.conditions:
        names = [v for v, _ in cond.params]
        seen = observed.get(cond.pred)
        for binding in product(*(objects_of(t) for _, t in cond.params)):
            atom = Atom(cond.pred, binding)
            if seen is not None and binding not in seen:
                continue  # no sensing action can ever observe it: it stays false, unread
            value = _ground_value(cond.condition, dict(zip(names, binding)), facts, uncertain, objects_of)
            if value is True:
                facts.add(atom)
            elif value is not False:
                clauses.extend(_definition(atom, value, init_line, derived))
    return replace(problem, facts=frozenset(facts), unknown=frozenset(unknown), clauses=tuple(clauses),
                   derived=tuple(derived))


_OBSERVABLE_LIMIT = 100_000  # ground sensing actions examined per condition, past which all are kept


class _Changing:
    """The atoms a static evaluation cannot decide: the uncertain ones, and every atom of a
    predicate some action changes (``_ground_value`` keeps what is ``in`` it as a literal)."""

    def __init__(self, uncertain, changed: set[str]):
        self.uncertain, self.changed = uncertain, changed

    def __contains__(self, atom) -> bool:
        return atom.pred in self.changed or atom in self.uncertain


def _observable(domain: Domain, facts, uncertain, objects_of) -> dict[str, set[tuple[str, ...]]]:
    """Per sensed condition's atom, the argument tuples some sensing action may observe: those
    where the precondition's conjuncts over the observed arguments alone are not made false by
    atoms no action changes (the other conjuncts are not looked at: what is kept is a superset).

    The others are never observed nor read (a condition's atom is read by its sensing actions
    only), so they get no definition and stay false: on minesweeper, a corner's condition is
    defined at the four corners, not at all sixteen cells. A condition whose sensing actions
    have more such bindings than ``_OBSERVABLE_LIMIT`` is left out of the result (all kept)."""
    changed = set()
    for a in domain.actions:
        changed |= _effect_predicates(a.effects)
    undecided = _Changing(uncertain, changed)
    preds = {c.pred for c in domain.conditions}
    out: dict[str, set[tuple[str, ...]]] = {}
    too_many: set[str] = set()
    for a in domain.actions:
        pred = a.observe.pred if a.observe is not None else None
        if pred not in preds or pred in too_many:
            continue
        used = [(v, t) for v, t in a.params if v in a.observe.args]
        if prod(len(objects_of(t)) for _, t in used) > _OBSERVABLE_LIMIT:
            too_many.add(pred)
            continue
        names = {v for v, _ in used}
        parts = a.precondition.args if isinstance(a.precondition, And) else (a.precondition,)
        test = And(tuple(f for f in parts if _free_variables(f) <= names))
        seen = out.setdefault(pred, set())
        for binding in product(*(objects_of(t) for _, t in used)):
            b = dict(zip((v for v, _ in used), binding))
            if _ground_value(test, b, facts, undecided, objects_of) is not False:
                seen.add(a.observe.substitute(b).args)
    return {p: v for p, v in out.items() if p not in too_many}


def _free_variables(f) -> set[str]:
    if isinstance(f, Atom):
        return {x for x in f.args if x.startswith("?")}
    if isinstance(f, Not):
        return _free_variables(f.arg)
    if isinstance(f, (And, Or)):
        return set().union(*(_free_variables(x) for x in f.args))
    if isinstance(f, Imply):
        return _free_variables(f.lhs) | _free_variables(f.rhs)
    return _free_variables(f.body) - {v for v, _ in f.params}


def _open_fluents(domain: Domain, mentioned: set[str], facts, uncertain, objects_of) -> set[Atom]:
    """The atoms LW1 leaves unknown that bklva leaves unknown too: those of a predicate that some
    action changes, that no state variable takes as a value, and that ``:init`` says nothing about
    (LW1 completes no :init, so an unstated atom is unknown to it; wumpus' ``-1f`` problems leave
    the gold's cell so). Where ``:init`` states atoms of a predicate, its unstated ones are false
    (the closed world per predicate): their hidden worlds agree, and the belief stays small
    (rocksample states the robot's cell and leaves 63 others unstated)."""
    changed = set()
    for a in domain.actions:
        changed |= _effect_predicates(a.effects)
    changed -= {c.pred for c in domain.conditions}
    values = {atom.pred for v in domain.variables for _, atom in v.values}
    out = set()
    for pred in sorted(changed - values - mentioned):
        for combo in product(*(objects_of(t) for t in domain.predicates.get(pred, ()))):
            a = Atom(pred, combo)
            if a not in facts and a not in uncertain:
                out.add(a)
    return out


def _ground_values(r, var: StateVariable, b: dict[str, str], facts, uncertain, objects_of, init_line) -> list[Atom]:
    """The value atoms of one ground variable (those whose ``when`` condition holds)."""
    values: list[Atom] = []
    for k, (qparams, atom) in enumerate(var.values):
        qnames = [v for v, _ in qparams]
        filt = var.filters[k] if var.filters else None
        for qb in product(*(objects_of(t) for _, t in qparams)):
            full = dict(b)
            full.update(zip(qnames, qb))
            if filt is not None:
                keep = _ground_value(filt, full, facts, uncertain, objects_of)
                if not isinstance(keep, bool):
                    raise r.unsupported(f"state variable {var.name!r}: the condition of a value (line "
                                        f"{var.line} of the domain) depends on atoms the initial state "
                                        "leaves open; bklva reads conditions over what :init states",
                                        init_line)
                if not keep:
                    continue
            values.append(atom.substitute(full))
    return list(dict.fromkeys(values))


def _neg(v):
    if isinstance(v, bool):
        return not v
    if isinstance(v, Literal):
        return v.negate()
    kind, items = v
    return ("or" if kind == "and" else "and", [_neg(x) for x in items])


def _join(kind: str, values):
    """And/or of ground values, simplified: True/False, a Literal, or (kind, [values])."""
    absorbing = kind == "or"  # True absorbs an or, False an and
    items = []
    for v in values:
        if isinstance(v, bool):
            if v == absorbing:
                return absorbing
            continue
        if isinstance(v, tuple) and v[0] == kind:
            items.extend(v[1])
        else:
            items.append(v)
    if not items:
        return not absorbing
    return items[0] if len(items) == 1 else (kind, items)


def _ground_value(f, b: dict[str, str], facts, uncertain, objects_of):
    """A lifted formula under ``b``: known atoms evaluated, uncertain ones kept as literals."""
    if isinstance(f, Atom):
        if f.pred == "=":
            x, y = (b.get(a, a) for a in f.args)
            return x == y
        a = f.substitute(b)
        return Literal(a) if a in uncertain else a in facts
    if isinstance(f, Not):
        return _neg(_ground_value(f.arg, b, facts, uncertain, objects_of))
    if isinstance(f, (And, Or)):
        return _join("and" if isinstance(f, And) else "or",
                     (_ground_value(x, b, facts, uncertain, objects_of) for x in f.args))
    if isinstance(f, Imply):
        return _join("or", (_neg(_ground_value(f.lhs, b, facts, uncertain, objects_of)),
                            _ground_value(f.rhs, b, facts, uncertain, objects_of)))
    if isinstance(f, (Exists, Forall)):
        names = [v for v, _ in f.params]
        values = []
        for combo in product(*(objects_of(t) for _, t in f.params)):
            inner = dict(b)
            inner.update(zip(names, combo))
            values.append(_ground_value(f.body, inner, facts, uncertain, objects_of))
        return _join("or" if isinstance(f, Exists) else "and", values)
    raise TypeError(f"not a formula: {f!r}")


def _definition(atom: Atom, value, init_line, derived: list) -> list[Clause]:
    """Clauses for ``atom <-> value`` (a literal or an and/or of values); ``derived`` hears
    ``(atom, value)``, for hidden worlds to evaluate.

    A condition over few atoms (at most ``PRIME_ATOMS``; minesweeper's "exactly k of the
    neighbours are mines" reads at most eight) is defined by its prime clauses over those atoms
    alone (``_prime_definition``): no atom of its own per part, and the inference the planner
    draws clause by clause is then as strong as the condition allows. A larger one gets an atom
    per nested and/or part (``lw1-part-N``, defined first), so its clauses stay linear in its size."""
    a = Literal(atom)
    if isinstance(value, Literal):
        derived.append((atom, value))
        return [Clause("or", (a.negate(), value), init_line), Clause("or", (a, value.negate()), init_line)]
    prime = _prime_definition(a, value, init_line)
    if prime is not None:
        derived.append((atom, value))
        return prime
    kind, items = value
    out: list[Clause] = []
    lits = []
    for x in items:
        if isinstance(x, Literal):
            lits.append(x)
            continue
        part = Atom(f"lw1-part-{sum(1 for d, _ in derived if d.pred.startswith('lw1-part-')) + 1}")
        out.extend(_definition(part, x, init_line, derived))
        lits.append(Literal(part))
    derived.append((atom, value))
    if kind == "or":
        return out + ([Clause("or", (a.negate(), *lits), init_line)]
                      + [Clause("or", (a, x.negate()), init_line) for x in lits])
    return out + ([Clause("or", (a.negate(), x), init_line) for x in lits]
                  + [Clause("or", (a, *(x.negate() for x in lits)), init_line)])


PRIME_ATOMS = 10  # a condition over more atoms gets part atoms (2**n points are tabulated)
PRIME_CLAUSES = 400  # nor more prime clauses than this (parity-like conditions have exponentially many)


def _prime_definition(a: Literal, value, init_line) -> list[Clause] | None:
    """``a <-> value`` as prime clauses over ``value``'s atoms: ``(not a) or C`` for each prime
    implicate C of ``value``, ``a or D`` for each of its negation; None where ``value`` reads
    more than ``PRIME_ATOMS`` atoms or has more than ``PRIME_CLAUSES`` of them.

    Conditions of one shape (the same formula over other atoms: every cell's "exactly two of my
    neighbours") share one computation (``_prime_shape``)."""
    atoms: dict[Atom, int] = {}
    shape = _shape(value, atoms)
    if len(atoms) > PRIME_ATOMS:
        return None
    got = _prime_shape(shape, len(atoms))
    if got is None:
        return None
    names = list(atoms)
    out = []
    for head, cubes in ((a.negate(), got[0]), (a, got[1])):
        for care, bits in cubes:  # the clause false exactly on the cube
            lits = tuple(Literal(names[i], not bits >> i & 1) for i in range(len(names)) if care >> i & 1)
            out.append(Clause("or", (head, *lits), init_line))
    return out


def _shape(value, atoms: dict[Atom, int]):
    """``value`` with each atom replaced by its index in ``atoms`` (filled in order of appearance)."""
    if isinstance(value, Literal):
        return (atoms.setdefault(value.atom, len(atoms)), value.positive)
    kind, items = value
    return (kind, tuple(_shape(x, atoms) for x in items))


@lru_cache(maxsize=4096)
def _prime_shape(shape, n: int):
    """(prime implicants of the shape's negation, prime implicants of the shape), each a tuple of
    ``(care, bits)`` cubes over atom indices; None past ``PRIME_CLAUSES``.

    The function is tabulated as a bit set over the 2**n assignments (bit j: assignment j, atom i
    true where bit i of j is), and the primes found by Quine-McCluskey merging. Written here: the
    conditions are small, and no maintained library gives prime implicates of a truth table
    without pulling in a computer-algebra system (sympy's POSform gives one cover, not every prime)."""
    full = (1 << (1 << n)) - 1
    columns = []
    for i in range(n):
        block = ((1 << (1 << i)) - 1) << (1 << i)  # assignments with bit i set, one period
        col, period = 0, 1 << (i + 1)
        for start in range(0, 1 << n, period):
            col |= block << start
        columns.append(col)
    table = _table(shape, columns, full)
    false_cubes = _primes(full & ~table, n)
    true_cubes = _primes(table, n)
    if false_cubes is None or true_cubes is None or len(false_cubes) + len(true_cubes) > PRIME_CLAUSES:
        return None
    return false_cubes, true_cubes


def _table(shape, columns, full) -> int:
    if isinstance(shape[0], int):
        col = columns[shape[0]]
        return col if shape[1] else full & ~col
    kind, items = shape
    out = 0 if kind == "or" else full
    for x in items:
        t = _table(x, columns, full)
        out = out | t if kind == "or" else out & t
    return out


def _primes(points: int, n: int) -> tuple[tuple[int, int], ...] | None:
    """The prime implicants of the set of assignments ``points`` (a bit set), as (care, bits) cubes."""
    full_care = (1 << n) - 1
    current = {(full_care, j) for j in range(1 << n) if points >> j & 1}
    primes: set[tuple[int, int]] = set()
    while current:
        merged, used = set(), set()
        for care, bits in current:
            for i in range(n):
                b = 1 << i
                if care & b and not bits & b and (care, bits | b) in current:
                    merged.add((care & ~b, bits))
                    used.add((care, bits))
                    used.add((care, bits | b))
        primes |= current - used
        if len(primes) > PRIME_CLAUSES:
            return None
        current = merged
    return tuple(sorted(primes, key=lambda c: (bin(c[0]).count("1"), -c[0], c[1])))


def _evaluate(value, world: set[Atom]) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, Literal):
        return (value.atom in world) == value.positive
    kind, items = value
    return (any if kind == "or" else all)(_evaluate(x, world) for x in items)


def complete_hidden(domain: Domain, problem: Problem, hidden: tuple[HiddenWorld, ...]) -> tuple[HiddenWorld, ...]:
    """Hidden worlds with the atoms of sensed conditions (and their parts) that hold in them."""
    if not problem.derived or not hidden:
        return hidden
    out = []
    for hw in hidden:
        world = set(hw.atoms)
        for atom, value in problem.derived:  # parts come before the atoms they define
            if _evaluate(value, world):
                world.add(atom)
            else:
                world.discard(atom)
        out.append(replace(hw, atoms=frozenset(world)))
    return tuple(out)
