"""Small RISE datasets written by hand, as a person would from docs/rise.md (shared by the RISE tests)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

PROPS = ["(hasflattopsurface table1)", "(isopencontainer box1)", "(isplaceable block1)"]
START = ["(handempty robot)", "(on block1 table1)", "(notblocked block1)", "(notblocked table1)", "(notblocked box1)",
         "(notinsideanycontainer block1)", *PROPS]


def _t(op: str, to: str, success: bool = True, **extra) -> dict:
    name, *args = op.strip("()").split()
    return {"operator": name, "args": args, "success": success, "to": to, **extra}


def block_in_box() -> dict:
    """Put block1 from table1 into box1: two four-step routes (look first, or walk to the box first)."""
    holding = [a for a in START if a not in ("(handempty robot)", "(on block1 table1)")] + ["(holding robot block1)"]
    start = list(START)
    states = [
        {"id": "start", "atoms": start, "visible": ["block1", "table1", "box1"],
         "transitions": [_t("(movetohandviewobject robot block1)", "looked"),
                         _t("(movetoreachobject robot box1)", "atbox")]},
        {"id": "looked", "atoms": start + ["(inhandview robot block1)"], "visible": ["block1", "table1"],
         "transitions": [_t("(pickobjectfromtop robot block1 table1)", "held")]},
        {"id": "held", "atoms": holding, "visible": ["block1"], "held": ["block1"],
         "transitions": [_t("(movetoreachobject robot box1)", "over")]},
        {"id": "over", "atoms": holding + ["(reachable robot box1)"], "visible": ["block1", "box1"], "held": ["block1"],
         "transitions": [_t("(placeobjectinside robot block1 box1)", "done")]},
        {"id": "done", "atoms": [a for a in START if a not in ("(on block1 table1)", "(notinsideanycontainer block1)")]
                                + ["(inside block1 box1)", "(reachable robot box1)"],
         "visible": ["block1", "box1"], "transitions": []},
        {"id": "atbox", "atoms": start + ["(reachable robot box1)"], "visible": ["box1", "table1", "block1"],
         "transitions": [_t("(movetohandviewobject robot block1)", "atbox-looked")]},
        {"id": "atbox-looked", "atoms": start + ["(reachable robot box1)", "(inhandview robot block1)"],
         "visible": ["block1", "table1"], "transitions": [_t("(pickobjectfromtop robot block1 table1)", "over")]},
    ]
    return json.loads(json.dumps({"format": "rise", "version": 1, "task": "block-in-box", "goal_pddl": "(inside block1 box1)",
            "goal_text": "Put the block in the box.",
            "objects": [{"name": "block1", "type": "block", "description": "wooden block"},
                        {"name": "table1", "type": "surface", "description": "table"},
                        {"name": "box1", "type": "receptacle", "description": "cardboard box"}],
            "initial": "start", "states": states}))  # no list shared between calls


def write(folder: Path, doc: dict, *, photos: bool = True) -> Path:
    """Write ``doc`` as ``folder/rise.json``, with a small PNG per state when ``photos``."""
    folder.mkdir(parents=True, exist_ok=True)
    if photos:
        for i, s in enumerate(doc["states"]):
            rel = f"photos/{s['id']}.png"
            (folder / "photos").mkdir(exist_ok=True)
            Image.fromarray(np.full((24, 32, 3), 40 + 20 * i, np.uint8)).save(folder / rel)
            s.setdefault("views", [{"camera": "phone", "rgb": rel}])
    (folder / "rise.json").write_text(json.dumps(doc, indent=1))
    return folder
