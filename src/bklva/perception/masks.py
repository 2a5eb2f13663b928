"""Masks in episode records: a bounding box and a run-length code of the box, row by row.

The code alternates runs of pixels outside and inside the mask, starting with outside
(so it may start with 0). Small enough to put in a JSON line per detection; the report
decodes it to draw the mask over the image.
"""

from __future__ import annotations

import numpy as np


def encode_mask(mask: np.ndarray) -> tuple[tuple[int, int, int, int], tuple[int, ...]]:
    """(column, row, width, height) of the mask's box and the runs inside it; an empty mask is all zeros."""
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        return (0, 0, 0, 0), ()
    r0, r1, c0, c1 = int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1
    flat = np.asarray(mask[r0:r1, c0:c1], dtype=bool).ravel()
    change = np.flatnonzero(np.diff(flat.astype(np.int8))) + 1
    edges = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(edges).tolist()
    if flat[0]:
        runs = [0] + runs
    return (c0, r0, c1 - c0, r1 - r0), tuple(int(x) for x in runs)


def decode_mask(box, rle, shape: tuple[int, int]) -> np.ndarray:
    """The full-image mask back from ``encode_mask``'s box and runs (pixels outside the image are dropped)."""
    h, w = shape
    out = np.zeros((h, w), dtype=bool)
    c0, r0, bw, bh = (int(x) for x in box)
    if bw <= 0 or bh <= 0:
        return out
    flat = np.zeros(bw * bh, dtype=bool)
    pos, inside = 0, False
    for n in rle:
        n = int(n)
        if n < 0:
            break
        if inside:
            flat[pos:pos + n] = True
        pos += n
        inside = not inside
    sub = flat[:bw * bh].reshape(bh, bw)
    rr, cc = slice(r0, min(h, r0 + bh)), slice(c0, min(w, c0 + bw))
    out[rr, cc] = sub[: out[rr, cc].shape[0], : out[rr, cc].shape[1]]
    return out
