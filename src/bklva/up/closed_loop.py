"""The closed-loop entry point for unified-planning problems: the next action, given what was observed.

>>> loop = UPClosedLoop(problem)
>>> a = loop.next_action()                       # the first action (a UP ActionInstance)
>>> a = loop.next_action({sensed_fluent: True})  # after a sensing action: what it observed
>>> a = loop.next_action()                       # after any other action

It returns None once the goal is known. This is bklva's agent (plan over the belief, act,
sense, replan on a contradicted assumption) run one step at a time by the caller, who
executes each action in the real world (``bklva.up.policy.ClosedLoop`` over bklva's own tasks).
"""

from __future__ import annotations

from collections.abc import Mapping

from bklva.errors import BklvaError
from bklva.pddl.ground import ground
from bklva.planners.fast_downward import FastDownwardConfig
from bklva.up.convert import from_up
from bklva.up.engine import action_instance, observed_fluent
from bklva.up.policy import ClosedLoop, PolicyConfig


class UPClosedLoop:
    def __init__(self, problem, *, config: PolicyConfig | None = None, planner: FastDownwardConfig | None = None):
        self.problem = problem
        self.task = ground(from_up(problem))
        self._loop = ClosedLoop(self.task, config=config, planner=planner)
        self._last = None

    @property
    def belief(self):
        """bklva's belief now (``known_true``, ``known_false``, ``worlds``)."""
        return self._loop.belief

    def next_action(self, observation: Mapping | None = None):
        """The next action (a UP ``ActionInstance``), or None once the goal is known.

        ``observation`` maps the last sensing action's observed fluent (a ground UP fluent
        expression, or its text such as ``"at(p1)"``) to its value (``True``/``False`` or
        UP's ``TRUE()``/``FALSE()``); give it after a sensing action and only then.
        """
        value = None
        last = self._last
        if observation is not None and not isinstance(observation, Mapping):
            raise BklvaError(f"an observation is a mapping from the sensed fluent to its value, got {observation!r}")
        if observation:
            if last is None or last.observe is None:
                what = "no action was given yet" if last is None else f"{last.name} observes nothing"
                raise BklvaError(f"unexpected observation {dict(observation)}: {what}")
            expected = observed_fluent(self.problem, last)
            for key, v in observation.items():
                if key is not expected and str(key) != str(expected):
                    raise BklvaError(f"the observation names {key}, which {last.name} does not observe "
                                     f"(it observes {expected})")
                if hasattr(v, "is_bool_constant") and v.is_bool_constant():
                    v = v.is_true()
                if not isinstance(v, bool):
                    raise BklvaError(f"the observed value of {expected} must be True or False, got {v!r}")
                value = v
        elif last is not None and last.observe is not None:
            raise BklvaError(f"{last.name} is a sensing action: give what it observed, "
                             f"{{{observed_fluent(self.problem, last)}: True or False}}")
        action = self._loop.next_action(value)
        self._last = action
        return None if action is None else action_instance(self.problem, action)
