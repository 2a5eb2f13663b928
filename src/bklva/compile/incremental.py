"""Incremental translation: one translated task per ground task, replans rewrite its initial state.

Between replans on the same object set (the same ground task) what the agent knows
grows, but the translated task need not change:

* **K-translation.** ``k_translate`` folds the known atoms that no action changes.
  Sensing makes more of them known at nearly every replan, so translating afresh
  would fold a slightly different set each time. Instead the translation of the
  first call is kept; a later knowledge state that still agrees with every atom it
  folded (same value) is written into its initial state - an unchanging atom that
  is not folded keeps its K-fluent for good, so this is the same knowledge, only
  less compactly put. When a folded atom is no longer known with its folded value
  (a perceiver's answer replaced it, a probabilistic belief dropped below its
  threshold), the task is translated afresh from the new knowledge.
* **World-tagged translation.** A tagged task over ``n`` tags represents any belief
  of at most ``n`` worlds in which every atom it folded as a constant has its folded
  value: the worlds go into the first tags, the remaining tags start ruled out (a
  ruled-out tag takes no part in any "known"). A belief of fewer than half as many
  worlds as tags is translated afresh, so a shrinking belief does not keep planning
  over a task many times its size (at most a logarithmic number of translations).

* **Discovered objects.** A ground task over more objects than the last one (an agent
  that has just discovered an object grounds one, reusing the old ground actions) gets the
  last K-translation extended to it (``bklva.compile.extend``): the old compiled actions are
  kept, only the new ground actions and the goal are translated, with the same folded atoms.
  Not in ``exact`` mode, since the extended task is numbered differently from a fresh one.

The reused task comes with its SAS+ text (``ClassicalTask.with_init`` keeps the SAS
template), so the planner writes only the initial-state section. Results depend only
on the ground task and the knowledge handed in (the known-true / known-false sets, or
the worlds) and on the earlier calls since ``clear()``: agents clear at the start of
every episode, so an episode's plans never depend on the episodes before it.

``Translator(exact=True)`` reuses a translation only where a fresh one would be the
same task (the same folded atoms; the same number of worlds and the same constants):
every task planned on is then identical to a fresh translation, so plans are too, and
only the translating and the writing of the SAS+ text are saved. The contingent agent
plans this way, which keeps its benchmark's runs (actions, planner calls) exactly as
they were; the robot agent reuses more. Fast Downward's greedy search may find another
plan for an equivalent but differently written task, so the two modes can differ in
the plans they find, never in what a plan means.

``Translator(incremental=False)`` translates afresh at every call (the behaviour before
this cache, for comparisons); ``set_incremental_default`` sets what ``Translator()``
does when not told.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from bklva.compile.classical import ClassicalTask
from bklva.compile.extend import extend_k_translation
from bklva.compile.ktranslate import k_translate_indexed
from bklva.compile.tagged import TagIndex, tagged_translate_indexed
from bklva.pddl.ground import GroundTask
from bklva.pddl.model import Atom, Clause

_DEFAULT = {"incremental": True, "extend": True}


def set_incremental_default(enabled: bool) -> None:
    """Whether a ``Translator()`` made without ``incremental=`` reuses translations (default True)."""
    _DEFAULT["incremental"] = bool(enabled)


def set_extend_default(enabled: bool) -> None:
    """Whether a ``Translator()`` made without ``extend=`` extends its last K-translation to a task over
    more objects (default True; off: such a task is translated afresh, as before ``bklva.compile.extend``)."""
    _DEFAULT["extend"] = bool(enabled)


@dataclass
class TranslationStats:
    k_calls: int = 0
    k_translations: int = 0
    k_extensions: int = 0  # translations extended to a task over more objects (not counted as translations)
    tagged_calls: int = 0
    tagged_translations: int = 0


@dataclass
class _KEntry:
    task: ClassicalTask
    index: dict[tuple[Atom, bool], int]
    fold_true: frozenset[Atom]
    fold_false: frozenset[Atom]
    tracks: bool = False  # translated with ``holding`` (fluents for the changing clauses)


@dataclass
class _TagEntry:
    task: ClassicalTask
    index: TagIndex
    const_true: frozenset[Atom]
    const_false: frozenset[Atom]


class Translator:
    """Translates a ground task from a knowledge state, reusing the last translation of that task.

    Entries are kept for the ``max_tasks`` ground tasks used last (one per object set, so
    an agent that discovers objects keeps only the recent ones).
    """

    def __init__(self, incremental: bool | None = None, *, exact: bool = False, max_tasks: int = 4,
                 extend: bool | None = None):
        self.incremental = _DEFAULT["incremental"] if incremental is None else bool(incremental)
        self.exact = exact
        self.extend = _DEFAULT["extend"] if extend is None else bool(extend)
        self.max_tasks = max_tasks
        self.stats = TranslationStats()
        self._lock = threading.Lock()
        self._k: dict[int, tuple[GroundTask, _KEntry]] = {}
        self._tagged: dict[int, tuple[GroundTask, _TagEntry]] = {}

    def clear(self) -> None:
        with self._lock:
            self._k.clear()
            self._tagged.clear()

    def _get(self, table: dict, task: GroundTask):
        hit = table.get(id(task))
        if hit is None or hit[0] is not task:  # keyed by identity; the task is held, so ids stay unique
            return self._extended(task) if table is self._k and self.extend and not self.exact and table else None
        table[id(task)] = table.pop(id(task))  # most recently used last
        return hit[1]

    def _extended(self, task: GroundTask) -> _KEntry | None:
        """The last K-translation extended to ``task``, a ground task over more objects
        (``bklva.compile.extend``; same folded atoms, which the caller checks against its knowledge)."""
        old_task, old = next(reversed(self._k.values()))
        if old.tracks:
            return None
        fold = dict.fromkeys(old.fold_true, True)
        fold.update(dict.fromkeys(old.fold_false, False))
        ext = extend_k_translation(old_task, old.task, old.index, fold, task)
        if ext is None:
            return None
        self.stats.k_extensions += 1
        entry = _KEntry(ext[0], ext[1], old.fold_true, old.fold_false)
        self._put(self._k, task, entry)
        return entry

    def _put(self, table: dict, task: GroundTask, entry) -> None:
        table.pop(id(task), None)
        table[id(task)] = (task, entry)
        while len(table) > self.max_tasks:
            table.pop(next(iter(table)))

    # -- K-translation -------------------------------------------------------------

    def k(self, task: GroundTask, known_true: Iterable[Atom], known_false: Iterable[Atom],
          holding: Iterable[Clause] | None = None) -> ClassicalTask:
        """The K-translation of ``task`` from this knowledge state (see the module docstring).

        ``holding`` as for ``k_translate``: it changes only the initial state of a task
        translated with it, so a translation is reused across different ``holding`` sets but
        not between a call with it and one without.
        """
        known_true, known_false = frozenset(known_true), frozenset(known_false)
        holding = None if holding is None else tuple(holding)
        with self._lock:
            self.stats.k_calls += 1
            entry = self._get(self._k, task) if self.incremental else None
            if entry is not None and entry.tracks != (holding is not None):
                entry = None
            if entry is not None and self.exact:
                changed = task.changed
                if (sum(1 for a in known_true if a not in changed) != len(entry.fold_true)
                        or sum(1 for a in known_false if a not in changed) != len(entry.fold_false)):
                    entry = None  # more (or fewer) atoms to fold: a fresh translation would differ
            if entry is None or not (entry.fold_true <= known_true and entry.fold_false <= known_false):
                self.stats.k_translations += 1
                ct, index, fixed = k_translate_indexed(task, known_true, known_false, holding=holding)
                if not self.incremental:
                    return ct
                entry = _KEntry(ct, index, frozenset(a for a, v in fixed.items() if v),
                                frozenset(a for a, v in fixed.items() if not v), holding is not None)
                self._put(self._k, task, entry)
                return ct
            index = entry.index
            init = {index[(a, True)] for a in known_true if (a, True) in index}
            init.update(index[(a, False)] for a in known_false if (a, False) in index)
            if holding is not None:
                init.update(index[(c, "holds")] for c in holding if (c, "holds") in index)
            return entry.task.with_init(init)

    # -- world-tagged translation --------------------------------------------------

    def tagged(self, task: GroundTask, worlds: Sequence[frozenset[Atom]]) -> ClassicalTask:
        """The world-tagged translation of ``task`` from the belief ``worlds``."""
        worlds = tuple(worlds)
        with self._lock:
            self.stats.tagged_calls += 1
            entry = self._get(self._tagged, task) if (self.incremental and worlds) else None
            if entry is not None:
                n = len(entry.index.out)
                fits = (n / 2 <= len(worlds) <= n
                        and all(entry.const_true <= w and entry.const_false.isdisjoint(w) for w in worlds))
                if fits and self.exact:
                    # a fresh translation folds exactly the atoms constant over these worlds
                    fits = len(worlds) == n and _constants(task, worlds) == entry.index.constant
                if fits:
                    return entry.task.with_init(entry.index.init(worlds))
            self.stats.tagged_translations += 1
            ct, index = tagged_translate_indexed(task, worlds)
            if self.incremental:
                self._put(self._tagged, task, _TagEntry(
                    ct, index, frozenset(a for a, v in index.constant.items() if v),
                    frozenset(a for a, v in index.constant.items() if not v)))
            return ct


def _constants(task: GroundTask, worlds: Sequence[frozenset[Atom]]) -> dict[Atom, bool]:
    """The atoms the tagged translation of ``worlds`` folds as constants (as ``tagged_translate`` does)."""
    changed = task.changed
    first = worlds[0]
    out = {}
    for p in task.fluents:
        if p in changed:
            continue
        v = p in first
        if all((p in w) == v for w in worlds):
            out[p] = v
    return out
