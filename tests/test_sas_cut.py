"""A task cut from another (with_actions) is written numbered as its base, with the same operators."""

import re
import sys
from pathlib import Path

from dataclasses import replace

from bklva.compile.ktranslate import k_translate
from bklva.pddl.ground import ground
from bklva.planners.sas import with_actions, write_sas
from bklva.tasks import make_world

sys.path.insert(0, str(Path(__file__).parent))
from test_incremental_ground import _task  # noqa: E402


def _operators(text: str) -> dict[str, tuple]:
    """Operator name -> (prevail, effects, cost) with variables named by their atoms."""
    names = re.findall(r"begin_variable\nvar\d+\n-?\d+\n2\nNegatedAtom (\S+)\(\)", text)
    out = {}
    for block in re.findall(r"begin_operator\n(.*?)\nend_operator", text, re.S):
        lines = block.split("\n")
        n = int(lines[1])
        prevail = tuple((names[int(v)], x) for v, x in (line.split() for line in lines[2:2 + n]))
        m = int(lines[2 + n])
        effects = []
        for line in lines[3 + n:3 + n + m]:
            t = line.split()
            k = int(t[0])
            conds = tuple((names[int(t[1 + 2 * i])], t[2 + 2 * i]) for i in range(k))
            effects.append((conds, names[int(t[1 + 2 * k])], t[2 + 2 * k], t[3 + 2 * k]))
        out[lines[0]] = (prevail, tuple(effects), lines[-1])
    return out


def test_a_cut_task_has_the_operators_of_the_same_task_written_alone():
    world = make_world("drawer-cleaning", 0, {"drawers": 2, "objects": 2})
    g = ground(_task(world))
    ct = k_translate(g, {a for a in world.atoms if a.pred == "handempty"}, ())
    keep = tuple(a for a in ct.actions if not (a.origin.kind == "sense" and a.origin.value))
    assert len(keep) < len(ct.actions)
    write_sas(ct)  # the base written first, as an agent does
    cut, alone = write_sas(with_actions(ct, keep)), write_sas(replace(ct, actions=keep))
    assert _operators(cut).keys() == _operators(alone).keys()
    assert cut.count("begin_rule") == alone.count("begin_rule")
    assert int(cut.split("end_metric\n")[1].split("\n")[0]) >= int(alone.split("end_metric\n")[1].split("\n")[0])
    assert _operators(cut) == _operators(alone)
