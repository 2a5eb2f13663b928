"""bklva: belief-space planning for robots that cannot see everything.

The pipeline, one module per stage::

    pddl/       read contingent PDDL, ground it, write classical PDDL
    belief/     the belief (possible worlds, known literals) and its updates
    compile/    the K-translation and the world-tagged translation, with the map back
    planners/   Fast Downward behind a small interface, outcomes as statuses
    agent/      the observe-update-plan-execute loop and its execution monitor
    envs/       environments: the contingent-PDDL simulator
    evaluation/ closed-loop runs, independent checks, tables

Quick use::

    from bklva import load_task, run_contingent
    task, warnings = load_task("domain.pddl", "problem.pddl", "hidden.pddl")
    for record in run_contingent(task):
        print(record.world, record.solved, record.executed)
"""

__version__ = "0.1.0"

from bklva.errors import BklvaError  # noqa: E402
from bklva.pddl.reader import load_task  # noqa: E402


def run_contingent(*args, **kwargs):
    """Closed-loop runs over hidden worlds; see :func:`bklva.evaluation.contingent.run_contingent`."""
    from bklva.evaluation.contingent import run_contingent as _run

    return _run(*args, **kwargs)


__all__ = ["BklvaError", "load_task", "run_contingent", "__version__"]
