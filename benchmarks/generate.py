"""Larger instances of the CLG contingent-planning families, in the bundled layout.

The CLG benchmark folder (``../shared/benchmarks/clg``) holds a few small instances of
each family; this script writes instances of the same shape at any size, so that what
is measured on the bundled ones (start-up time, planning, sensing) can be measured on
larger ones too. Each instance is a folder with ``d.pddl`` (the domain), ``p.pddl``
(the problem) and ``hidden.pddl`` (one ``(:hidden ...)`` form per true world, one
closed-loop run each), read by ``bklva contingent`` and ``benchmarks/clg.py --clg``.

Families and their sizes (the bundled instances are the defaults' smaller cousins):

* ``wumpus --size N [--pairs K]``: an N x N grid, start p1-1, gold at pN-N; K pairs of
  diagonal neighbours on the main diagonal (p(i)-(i+1), p(i+1)-(i) for i = 2 ... K+1,
  K = N-2 by default, as in wumpus05 and wumpus07); one cell of each pair is safe, the
  other holds a wumpus, a pit or both, sensed by stench and breeze next to it. Hidden
  worlds: a wumpus in one cell of each pair (2**K of them, as bundled).
* ``doors --size N``: an N x N grid, start and goal in the middle of the first and last
  row; every second row (2, 4, ...) is a wall with one open door at an unknown place,
  sensed from the next cell. Hidden worlds: every placement of the doors (N**walls).

* ``colorballs --size N [--balls B]``: an N x N grid with a bin of each of four colours in
  the corners; B balls, each at an unknown place (not a corner, from 3 x 3 on) and of an
  unknown colour, to be found, sensed and trashed in the bin of their colour. Hidden
  worlds: every placement and colouring ((places x 4)**B).
* ``ebtcs --size N``: a bomb in one of N packages, one toilet (N hidden worlds).
* ``localize --size N`` (odd): an N x N maze whose first and last columns and odd rows are
  free; the start is unknown, the agent senses which sides are free. Hidden worlds: every
  start (the bundled ones sample them).

Where a family has more hidden worlds than ``--hidden`` (default 256), that many are
drawn without replacement with ``--seed`` and written in their enumeration order.

The files are written by this script (no upstream file is copied); their layout and
formatting follow the bundled ones so that a reader of those reads these alike.

    python benchmarks/generate.py wumpus --size 10 --out /tmp/wumpus10
    python benchmarks/generate.py wumpus --size 10 --pairs 4 --out /tmp/wumpus10-4
    python benchmarks/generate.py doors --size 9 --out /tmp/doors9
    python benchmarks/generate.py colorballs --size 5 --balls 2 --out /tmp/colorballs-5-2
"""

from __future__ import annotations

import argparse
import random
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

DEFAULT_HIDDEN = 256
EXIT_OK, EXIT_USAGE = 0, 2


class UsageError(Exception):
    """A size or option the family cannot take."""


# --------------------------------------------------------------------------- shared pieces

def cell(i: int, j: int) -> str:
    return f"p{i}-{j}"


def grid_adjacency(n: int) -> list[str]:
    """``(adj a b)`` both ways between grid neighbours: along rows first, then columns (as bundled)."""
    out = []
    for i in range(1, n):
        for j in range(1, n + 1):
            a, b = cell(i, j), cell(i + 1, j)
            out += [f"(adj {a} {b})", f"(adj {b} {a})"]
    for j in range(1, n):
        for i in range(1, n + 1):
            a, b = cell(i, j), cell(i, j + 1)
            out += [f"(adj {a} {b})", f"(adj {b} {a})"]
    return out


def neighbours(c: tuple[int, int], n: int) -> list[tuple[int, int]]:
    i, j = c
    return [(a, b) for a, b in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)) if 1 <= a <= n and 1 <= b <= n]


def hidden_file(name: str, worlds: Sequence[Sequence[str]]) -> str:
    lines = [f"(define (problem {name})"]
    lines += ["    (:hidden " + " ".join(w) + ")" for w in worlds]
    return "\n".join(lines) + "\n)\n"


def chosen_worlds(count: int, make: Callable[[int], list[str]], limit: int, seed: int) -> list[list[str]]:
    """Worlds 0 ... count-1 built by ``make``; at most ``limit`` of them, a seeded sample kept in order."""
    if count <= limit:
        return [make(k) for k in range(count)]
    picked = sorted(random.Random(seed).sample(range(count), limit))
    return [make(k) for k in picked]


def digits(k: int, base: int, width: int) -> list[int]:
    """``k`` in ``base`` with ``width`` digits, most significant first (the last varies fastest)."""
    out = []
    for _ in range(width):
        k, r = divmod(k, base)
        out.append(r)
    return out[::-1]


# --------------------------------------------------------------------------- wumpus

WUMPUS_DOMAIN = """(define (domain wumpus)

   (:requirements :strips :typing)
   (:types pos )
   (:predicates (adj ?i ?j - pos) (at ?i - pos) (safe ?i - pos)
                (wumpus-at ?x - pos) (alive) (stench ?i - pos)
                (gold-at ?i - pos) (got-the-treasure)
                (breeze ?i - pos) (pit-at ?p - pos) )
   (:constants
{constants}
     - pos
   )

   (:action move
      :parameters (?i - pos ?j - pos )
      :precondition (and (adj ?i ?j) (at ?i) (alive) (safe ?j) )
      :effect  (and (not (at ?i)) (at ?j))
   )

   (:action smell_wumpus
     :parameters (?pos - pos )
     :precondition (and (alive) (at ?pos) )
     :observe (stench ?pos)
   )

   (:action feel-breeze
     :parameters (?pos - pos )
     :precondition (and (alive) (at ?pos) )
     :observe (breeze ?pos)
   )

   (:action grab
      :parameters ( ?i - pos)
      :precondition (and (at ?i) (gold-at ?i) (alive))
      :effect (and (got-the-treasure) (not (gold-at ?i)))
   )
)
"""


def wumpus_pairs(n: int, pairs: int | None) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    k = n - 2 if pairs is None else pairs
    if n < 3:
        raise UsageError("wumpus needs --size of at least 3")
    if not 1 <= k <= n - 2:
        raise UsageError(f"wumpus --size {n} takes --pairs from 1 to {n - 2}")
    return [((i, i + 1), (i + 1, i)) for i in range(2, k + 2)]


def _sensor_clauses(sense: str, cause: str, candidates: list[tuple[int, int]], n: int) -> list[str]:
    """A cell senses ``sense`` exactly when a neighbouring candidate holds ``cause``."""
    out = []
    cand = set(candidates)
    sensing = sorted({m for c in candidates for m in neighbours(c, n)} - cand)
    for s in sensing:
        near = [c for c in neighbours(s, n) if c in cand]
        out.append(f"(or (not ({sense} {cell(*s)})) " + " ".join(f"({cause} {cell(*c)})" for c in near) + ")")
        out += [f"(or ({sense} {cell(*s)}) (not ({cause} {cell(*c)})))" for c in near]
        out.append("")
    return out


def wumpus(n: int, pairs: int | None, limit: int, seed: int) -> dict[str, str]:
    diag = wumpus_pairs(n, pairs)
    candidates = [c for p in diag for c in p]
    name = f"wumpus-{n}" + ("" if pairs is None else f"-{pairs}")
    constants = "\n".join(f"    {cell(i, j)}" for i in range(1, n + 1) for j in range(1, n + 1))
    init = [f"(at {cell(1, 1)})", "(alive)", *grid_adjacency(n), "", f"(gold-at {cell(n, n)})", ""]
    init += [f"(safe {cell(i, j)})" for i in range(1, n + 1) for j in range(1, n + 1) if (i, j) not in candidates]
    init.append("")
    for a, b in diag:
        init += ["(oneof", f"  (safe {cell(*a)})", f"  (safe {cell(*b)})", ")"]
    init += ["", " ;;; Safes"]
    for c in candidates:
        x = cell(*c)
        init += [f"(or (not (safe {x})) (not (wumpus-at {x})))", f"(or (not (safe {x})) (not (pit-at {x})))",
                 f"(or (safe {x}) (wumpus-at {x}) (pit-at {x}))", ""]
    init += [" ;;; Wumpuses", *_sensor_clauses("stench", "wumpus-at", candidates, n)]
    init += [" ;;; Pits", *_sensor_clauses("breeze", "pit-at", candidates, n)]
    problem = (f"(define (problem {name})\n(:domain wumpus)\n\n   (:init\n    (and\n"
               + "\n".join(("     " + line) if line else "" for line in init)
               + "\n     )\n    )\n      (:goal (and (got-the-treasure) (alive)) )\n)\n")

    def world(k: int) -> list[str]:
        atoms = []
        for choice, (a, b) in zip(digits(k, 2, len(diag)), diag):
            safe, w = (b, a) if choice == 0 else (a, b)
            atoms += [f"(safe {cell(*safe)})", f"(wumpus-at {cell(*w)})"]
            atoms += [f"(stench {cell(*m)})" for m in sorted(neighbours(w, n)) if m not in candidates]
        return atoms

    worlds = chosen_worlds(2 ** len(diag), world, limit, seed)
    return {"d.pddl": WUMPUS_DOMAIN.format(constants=constants), "p.pddl": problem,
            "hidden.pddl": hidden_file(name.replace("-", "", 1), worlds)}


# --------------------------------------------------------------------------- doors

DOORS_DOMAIN = """(define (domain doors)

   (:requirements :strips :typing)
   (:types pos )
   (:predicates (adj ?i ?j) (at ?i)  (opened ?i) )

   (:action sense-door
      :parameters (?i - pos ?j - pos )
      :precondition   (and (at ?i) (adj ?i ?j))
      :observe (opened ?j) )

   (:action move
      :parameters (?i - pos ?j - pos )
      :precondition (and (adj ?i ?j) (at ?i) (opened ?j))
      :effect  (and (not (at ?i)) (at ?j))
      )
)
"""


def doors(n: int, limit: int, seed: int) -> dict[str, str]:
    if n < 3:
        raise UsageError("doors needs --size of at least 3")
    walls = list(range(2, n, 2))
    mid = (n + 1) // 2
    name = f"doors-{n}"
    objects = "\n".join(f"    {cell(i, j)}" for i in range(1, n + 1) for j in range(1, n + 1))
    init = [f"(at {cell(1, mid)})"]
    for i in range(1, n + 1):
        if i in walls:
            init += ["(oneof", *(f"   (opened {cell(i, j)})" for j in range(1, n + 1)), ")"]
        else:
            init += [f"   (opened {cell(i, j)})" for j in range(1, n + 1)]
    init += grid_adjacency(n)
    problem = (f"(define (problem {name})\n(:domain doors)\n (:objects\n{objects}\n - pos\n    )\n"
               "   (:init\n    (and\n" + "\n".join("     " + line for line in init)
               + f"\n    )\n    )\n    (:goal (and (at {cell(n, mid)}))\n))\n")

    def world(k: int) -> list[str]:
        return [f"(opened {cell(i, j + 1)})" for i, j in zip(walls, digits(k, n, len(walls)))]

    worlds = chosen_worlds(n ** len(walls), world, limit, seed)
    return {"d.pddl": DOORS_DOMAIN, "p.pddl": problem, "hidden.pddl": hidden_file(name, worlds)}


# --------------------------------------------------------------------------- colorballs

COLORBALLS_DOMAIN = """(define (domain colorballs)

   (:requirements :strips :typing)
   (:types pos obj col gar)
   (:predicates (color ?o ?c) (trashed ?o) (garbage-color ?t ?c) (garbage-at ?t ?p)
                (adj ?i ?j)  (at ?i) (holding ?o) (obj-at ?o ?i) )

   (:action observe-color
     :parameters (?c - col ?o - obj)
     :precondition (holding ?o)
     :observe (color ?o ?c)
   )

   (:action observe-ball
      :parameters (?pos - pos ?o - obj)
      :precondition (at ?pos)
      :observe (obj-at ?o ?pos))

   (:action move
      :parameters (?i - pos ?j - pos )
      :precondition (and (adj ?i ?j) (at ?i))
      :effect (and (not (at ?i)) (at ?j)))

   (:action pickup
      :parameters (?o - obj ?i - pos)
      :precondition (and (at ?i) (obj-at ?o ?i))
      :effect (and (holding ?o) (not (obj-at ?o ?i))))

   (:action trash
      :parameters (?o - obj ?c - col ?t - gar ?p - pos)
      :precondition (and (color ?o ?c) (holding ?o) (garbage-at ?t ?p) (at ?p))
      :effect (when (garbage-color ?t ?c) (trashed ?o) )
      )
)
"""
COLORS = ("red", "blue", "green", "purple")


def colorballs(n: int, balls: int, limit: int, seed: int) -> dict[str, str]:
    """An n x n grid, a bin of each colour in a corner, ``balls`` balls of unknown place and colour."""
    if n < 2 or balls < 1:
        raise UsageError("colorballs needs --size of at least 2 and --balls of at least 1")
    name = f"colorballs-{n}-{balls}"
    corners = {(1, 1), (1, n), (n, 1), (n, n)}
    places = [cell(i, j) for i in range(1, n + 1) for j in range(1, n + 1) if n == 2 or (i, j) not in corners]
    bins = [(f"t{k + 1}", cell(*c), col) for k, (c, col) in
            enumerate(zip(((1, 1), (1, n), (n, 1), (n, n)), ("red", "blue", "green", "purple")))]
    objects = ([f"    o{b}" for b in range(1, balls + 1)] + ["", " - obj"]
               + [f"    {cell(i, j)}" for i in range(1, n + 1) for j in range(1, n + 1)] + ["", " - pos"]
               + [f"    {c}" for c in ("red", "blue", "purple", "green")] + ["", " - col"]
               + [f"    {t}" for t, _, _ in bins] + ["", " - gar"])
    init = [f"(at {cell(1, 1) if n == 2 else cell(2, 2)})"]
    init += [f"(garbage-at {t} {p})" for t, p, _ in bins] + [f"(garbage-color {t} {c})" for t, _, c in bins]
    init += ["", *grid_adjacency(n), ""]
    for b in range(1, balls + 1):
        init += ["(oneof", *(f"   (obj-at o{b} {p})" for p in places), ")"]
    for b in range(1, balls + 1):
        init += ["(oneof", *(f"  (color o{b} {c})" for c in COLORS), ")"]
    goal = "\n".join(f"    (trashed o{b})" for b in range(1, balls + 1))
    problem = (f"(define (problem {name})\n(:domain colorballs)\n\n (:objects\n" + "\n".join(objects)
               + "\n    )\n   (:init\n    (and\n" + "\n".join(("     " + x) if x else "" for x in init)
               + f"\n    )\n    )\n    (:goal (and\n{goal}\n)))\n")
    per_ball = len(places) * len(COLORS)

    def world(k: int) -> list[str]:
        atoms = []
        for b, d in enumerate(digits(k, per_ball, balls), start=1):
            p, c = divmod(d, len(COLORS))
            atoms += [f"(obj-at o{b} {places[p]})", f"(color o{b} {COLORS[c]})"]
        return atoms

    worlds = chosen_worlds(per_ball ** balls, world, limit, seed)
    return {"d.pddl": COLORBALLS_DOMAIN, "p.pddl": problem, "hidden.pddl": hidden_file(name, worlds)}


# --------------------------------------------------------------------------- ebtcs

EBTCS_DOMAIN = """(define (domain btcs)
  (:types package bomb toilet)
  (:predicates
   (in ?p - package ?b - bomb)
   (defused ?b - bomb)
   (nclog ?toilet - toilet)
)

  (:action senseP
   :parameters (?p - package ?b - bomb)
   :observe (in ?p ?b))

  (:action dunk
   :parameters (?p - package
                ?b - bomb
                ?t - toilet)
   :precondition (and (nclog ?t) (in ?p ?b))
   :effect (and (defused ?b)
                (not (nclog ?t))))

 (:action flush
  :parameters (?t - toilet)
  :effect (nclog ?t))
)
"""


def ebtcs(n: int, limit: int, seed: int) -> dict[str, str]:
    """One bomb in one of ``n`` packages, one toilet."""
    if n < 1:
        raise UsageError("ebtcs needs --size of at least 1")
    name = f"btcs-{n}-1"
    pkgs = [f"p{i}" for i in range(n)]
    problem = (f"(define (problem {name})\n(:domain btcs)\n(:objects\nb0 - bomb\n" + "\n".join(pkgs)
               + "\n- package\nt0\n- toilet\n)\n(:init\n" + "\n".join(f"(unknown (in {p} b0))" for p in pkgs)
               + "\n(oneof\n" + "\n".join(f"(in {p} b0)" for p in pkgs) + "\n)\n)\n(:goal (defused b0))\n)\n")
    worlds = chosen_worlds(n, lambda k: [f"(in {pkgs[k]} b0)"], limit, seed)
    return {"d.pddl": EBTCS_DOMAIN, "p.pddl": problem, "hidden.pddl": hidden_file(name, worlds)}


# --------------------------------------------------------------------------- localize

MOVES = {"up": (0, 1), "down": (0, -1), "left": (-1, 0), "right": (1, 0)}


def localize(n: int, limit: int, seed: int) -> dict[str, str]:
    """An n x n maze (the first and last columns and every odd row free), the start unknown;
    moves and a check of which sides are free."""
    if n < 3 or n % 2 == 0:
        raise UsageError("localize needs an odd --size of at least 3")
    free = [(i, j) for j in range(1, n + 1) for i in range(1, n + 1) if i in (1, n) or j % 2 == 1]
    is_free = set(free)
    lines = ["(define (domain sliding-doors)", "", "   (:requirements :strips :typing)", "   (:types pos )",
             "   (:predicates (ok) ( at ?i ) (free-up) (free-down) (free-left) (free-right) )",
             "   (:constants " + " ".join(cell(*c) for c in sorted(free)) + " - pos", " )", ""]
    lines += [f"   (:action sense-{d}\n     :observe (free-{d}) )\n" for d in MOVES]
    for d, (di, dj) in MOVES.items():
        lines += [f"   (:action move-{d}", f"     :precondition (and (ok) (free-{d}))", "     :effect (and (not (ok))"]
        for c in sorted(free):
            to = (c[0] + di, c[1] + dj)
            if to in is_free:
                lines.append(f"       (when (and (at {cell(*c)})) (and (at {cell(*to)}) (not (at {cell(*c)}))))")
        lines.append("   ))")
    lines += ["   (:action checking", "     :parameters ()", "     :effect (and (ok)"]
    for c in sorted(free):
        sides = [f"(free-{d})" if (c[0] + di, c[1] + dj) in is_free else f"(not (free-{d}))"
                 for d, (di, dj) in MOVES.items()]
        lines.append(f"       (when (and (not (ok)) (at {cell(*c)})) (and {' '.join(sides)}))")
    lines += [" )) )", ""]
    name = f"sliding-doors-{n}"
    problem = (f"(define (problem {name})\n(:domain sliding-doors)\n\n   (:init\n    (and\n     (oneof\n"
               + "\n".join(f"      (at {cell(*c)})" for c in free) + " )\n  )\n )\n"
               + f"    (:goal  (at {cell(n, n)})))\n")
    worlds = chosen_worlds(len(free), lambda k: [f"(at {cell(*free[k])})"], limit, seed)
    return {"d.pddl": "\n".join(lines), "p.pddl": problem, "hidden.pddl": hidden_file(name, worlds)}


# --------------------------------------------------------------------------- command line

def build(args: argparse.Namespace) -> dict[str, str]:
    if args.pairs is not None and args.family != "wumpus":
        raise UsageError(f"--pairs is for wumpus, not {args.family}")
    if args.balls is not None and args.family != "colorballs":
        raise UsageError(f"--balls is for colorballs, not {args.family}")
    if args.family == "wumpus":
        return wumpus(args.size, args.pairs, args.hidden, args.seed)
    if args.family == "colorballs":
        return colorballs(args.size, 1 if args.balls is None else args.balls, args.hidden, args.seed)
    return FAMILIES[args.family](args.size, args.hidden, args.seed)


FAMILIES: dict[str, Callable[..., dict[str, str]]] = {
    "wumpus": wumpus, "doors": doors, "colorballs": colorballs, "ebtcs": ebtcs, "localize": localize}


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="Write a larger instance of a CLG family (d.pddl, p.pddl, hidden.pddl).")
    p.add_argument("family", choices=sorted(FAMILIES))
    p.add_argument("--size", type=int, required=True, metavar="N", help="the family's size (see the module help)")
    p.add_argument("--pairs", type=int, default=None, metavar="K",
                   help="wumpus: diagonal pairs with a hazard (default N-2)")
    p.add_argument("--balls", type=int, default=None, metavar="B", help="colorballs: balls (default 1)")
    p.add_argument("--hidden", type=int, default=DEFAULT_HIDDEN, metavar="M",
                   help=f"at most M hidden worlds, a seeded sample when there are more (default {DEFAULT_HIDDEN})")
    p.add_argument("--seed", type=int, default=0, help="seed of that sample (default 0)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to write (created)")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(argv)
    try:
        if args.size < 1 or args.size > 200:
            raise UsageError("--size must be between 1 and 200")
        if args.hidden < 1:
            raise UsageError("--hidden must be at least 1")
        files = build(args)
    except UsageError as exc:
        print(f"generate.py: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        args.out.mkdir(parents=True, exist_ok=True)
        for name, text in files.items():
            (args.out / name).write_text(text)
    except OSError as exc:
        print(f"generate.py: cannot write {args.out}: {exc.strerror}", file=sys.stderr)
        return EXIT_USAGE
    print(args.out)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
