"""The ``skill(obj:type, ...)[params]`` action format of the paper's planner prompts.

Ground actions inside bklva are PDDL calls, ``(pickobjectfromtop robot cup1 table1)``;
the prompts show them as ``PickObjectFromTop(robot:robot, cup1:cup, table1:surface)[]``.
Plans are parsed strictly: the first malformed line ends the plan, and the reason is kept.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache

from bklva.pddl.sexpr import balanced_end
from bklva.tasks import robot_domain
from bklva.tasks.predicates import LOOK_SCHEMAS, domain_path

_SKILL = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\((.*)\)\[(.*)\]$")


@lru_cache(maxsize=1)
def _source() -> tuple[dict[str, str], dict[str, str]]:
    """Skill display names (as written in the domain file) and each action's PDDL text."""
    text = domain_path().read_text()
    names: dict[str, str] = {}
    blocks: dict[str, str] = {}
    for m in re.finditer(r"\(:action\s+([^\s()]+)", text):
        start = m.start()
        end = balanced_end(text, start) or len(text)
        names[m.group(1).lower()] = m.group(1)
        block = "\n".join(line for line in text[start:end].splitlines() if not line.strip().startswith(";"))
        blocks[m.group(1).lower()] = block
    return names, blocks


def display_name(schema: str) -> str:
    return _source()[0].get(schema, schema)


def paper_actions(domain):
    """The domain's operators a baseline may use: the paper's, without bklva's looks at visual facts."""
    return [a for a in domain.actions if a.name not in LOOK_SCHEMAS]


def format_action(action: str, types: dict[str, str]) -> str:
    """``(pickobjectfromtop robot cup1 table1)`` -> ``PickObjectFromTop(robot:robot, cup1:cup, table1:surface)[]``."""
    parts = action.strip("()").split()
    return f"{display_name(parts[0])}(" + ", ".join(f"{a}:{types.get(a, 'object')}" for a in parts[1:]) + ")[]"


def options_text() -> str:
    """Every skill with its typed arguments, an empty continuous space, and its PDDL definition."""
    names, blocks = _source()
    domain = robot_domain()
    out = []
    for a in paper_actions(domain):
        types = ", ".join(t for _, t in a.params)
        out.append(f"{names.get(a.name, a.name)}: types=[{types}], params_space=Box([], [], (0,), float32)\n{blocks.get(a.name, '')}")
    return "\n\n".join(out)


def type_hierarchy() -> str:
    return robot_domain().type_hierarchy()


@dataclass(frozen=True)
class ParsedPlan:
    actions: tuple[str, ...]  # ground PDDL calls
    error: str | None  # why parsing stopped early (None: every line read)
    lines: int  # plan lines seen


def parse_plan(text: str, types: dict[str, str]) -> ParsedPlan:
    """Read the lines after ``Plan:``; stop at the first line that is not a valid skill call."""
    domain = robot_domain()
    schemas = {a.name: a for a in paper_actions(domain)}
    body = text or ""
    idx = body.find("Plan:")
    if idx < 0:
        return ParsedPlan((), "the reply has no 'Plan:' line", 0)
    lines = [ln.strip() for ln in body[idx + len("Plan:"):].splitlines() if ln.strip()]
    actions: list[str] = []
    for n, line in enumerate(lines, 1):
        m = _SKILL.match(line)
        if not m:
            return ParsedPlan(tuple(actions), f"plan line {n} is not 'skill(obj:type, ...)[params]': {line[:120]!r}", len(lines))
        schema = m.group(1).lower()
        if schema not in schemas:
            return ParsedPlan(tuple(actions), f"plan line {n}: unknown skill {m.group(1)!r}", len(lines))
        args = [a.strip() for a in m.group(2).split(",")] if m.group(2).strip() else []
        objs = []
        for a in args:
            name, sep, typ = a.partition(":")
            name, typ = name.strip().lower(), typ.strip().lower()
            if not sep or not name:
                return ParsedPlan(tuple(actions), f"plan line {n}: argument {a!r} is not 'object:type'", len(lines))
            if name not in types:
                return ParsedPlan(tuple(actions), f"plan line {n}: unknown object {name!r}", len(lines))
            objs.append(name)
        params = schemas[schema].params
        if len(objs) != len(params):
            return ParsedPlan(tuple(actions), f"plan line {n}: {m.group(1)} takes {len(params)} objects, got {len(objs)}", len(lines))
        for o, (_, t) in zip(objs, params):
            if not domain.is_subtype(types[o], t):
                return ParsedPlan(tuple(actions), f"plan line {n}: {o} is a {types[o]}, {m.group(1)} wants a {t}", len(lines))
        if m.group(3).strip():
            return ParsedPlan(tuple(actions), f"plan line {n}: {m.group(1)} takes no continuous parameters", len(lines))
        actions.append("(" + " ".join([schema, *objs]) + ")")
    return ParsedPlan(tuple(actions), None, len(lines))
