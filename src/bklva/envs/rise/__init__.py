"""RISE: a real-image interactive symbolic environment, stored as a folder.

A RISE dataset is a transition graph over annotated states (the paper's appendix,
"Simulated Environment Setup"): each state has its camera images, the objects in
view and in the gripper, and its true atoms; each transition is labelled with an
operator, its arguments and whether it succeeds. The format, key by key, is in
``docs/rise.md`` and in the JSON Schema ``rise.schema.json`` next to this file.

Layout::

    <folder>/rise.json                       the index
    <folder>/<any path>.png|.jpg             RGB image of one view (paths are relative)
    <folder>/<any path>.npy                  optional: float32 depth in metres, int32 segmentation

Parts: ``dataset`` (reading and checking), ``graph`` (goal, reachability, the optimum),
``env`` (``RiseEnv``), ``export`` (from a generated task), ``author`` (``write_new_rise``,
``fill_rise``; ``bklva.app.rise.new_rise`` runs the agent for a starter dataset), ``reference``
(import of the reference implementation's datasets: ``mockspot`` reads the layout it publishes,
``transition_system.yaml`` and ``state_info/``; its earlier ``graph.json`` is read too).
"""

from bklva.envs.rise.author import FillResult, fill_rise, write_new_rise
from bklva.envs.rise.dataset import (
    FAILED,
    FORMAT,
    INDEX,
    VERSION,
    RiseCheck,
    RiseDataset,
    RiseObject,
    RiseState,
    RiseTransition,
    RiseView,
    check_rise,
    load_rise,
    parse_atom,
    rise_schema,
    schema_path,
    translate_dataset_goal,
    validate_rise,
)
from bklva.envs.rise.env import RiseEnv, observed_atom
from bklva.envs.rise.export import export_rise
from bklva.envs.rise.graph import rise_optimum, rise_shortest_path
from bklva.envs.rise.reference import import_reference

__all__ = ["FAILED", "FORMAT", "INDEX", "VERSION", "FillResult", "RiseCheck", "RiseDataset", "RiseEnv", "RiseObject",
           "RiseState", "RiseTransition", "RiseView", "check_rise", "export_rise", "fill_rise", "import_reference",
           "load_rise", "observed_atom", "parse_atom", "rise_optimum", "rise_schema", "rise_shortest_path",
           "schema_path", "translate_dataset_goal", "validate_rise", "write_new_rise"]
