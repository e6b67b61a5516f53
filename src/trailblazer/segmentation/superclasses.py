"""FLAIR's 19 land-cover classes grouped into Trailblazer's five off-road superclasses.

The table is data: each FLAIR-one class (code 1–19 in the ``MSK_<id>.tif``
masks, with its official name) maps to one of the project's semantic codes,
ordered by risk: 1 traversable, 2 non-traversable, 3 vegetation, 4 obstacle,
5 water. FLAIR's *snow* (code 14) is not in the paper's grouping; it maps to
0, which is ignored by the loss and the IoU.

Examples
--------
>>> import numpy as np
>>> flair_to_semantic(np.array([[1, 5, 10], [14, 6, 16]], dtype=np.uint8))
array([[4, 5, 1],
       [0, 3, 2]], dtype=uint8)
>>> SUPERCLASS_NAMES[3]
'vegetation'
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trailblazer.errors import InputError

__all__ = [
    "FlairClass",
    "FLAIR_CLASSES",
    "SUPERCLASS_NAMES",
    "SEMANTIC_CODES",
    "IGNORED",
    "TABLE_VERSION",
    "PAPER_IOU",
    "PAPER_MIOU",
    "flair_lookup_table",
    "flair_to_semantic",
]

#: Version string recorded in saved models; bump when the table changes.
TABLE_VERSION = "flair19-superclass5-v1"

#: Semantic code meaning "unknown / ignored" (not a class the network predicts).
IGNORED = 0

#: Names of the project's semantic codes (0 = unknown / ignored).
SUPERCLASS_NAMES: dict[int, str] = {
    0: "ignored",
    1: "traversable",
    2: "non-traversable",
    3: "vegetation",
    4: "obstacle",
    5: "water",
}

#: The five codes the network predicts, in order (its output channel ``k`` is code ``k + 1``).
SEMANTIC_CODES: tuple[int, ...] = (1, 2, 3, 4, 5)

#: Per-superclass IoU (%) reported by the Trailblazer paper (SegFormer on FLAIR-one).
PAPER_IOU: dict[int, float] = {1: 71.88, 2: 52.96, 3: 73.25, 4: 77.88, 5: 82.50}
#: Mean IoU (%) reported by the paper.
PAPER_MIOU = 71.69


@dataclass(frozen=True)
class FlairClass:
    """One FLAIR-one class: its mask code, official name and Trailblazer superclass."""

    code: int
    name: str
    semantic: int

    @property
    def superclass(self) -> str:
        """Name of the superclass the class belongs to."""
        return SUPERCLASS_NAMES[self.semantic]


#: The 19 FLAIR-one classes (codes and names as in the FLAIR datapaper) and their superclass.
FLAIR_CLASSES: tuple[FlairClass, ...] = (
    FlairClass(1, "building", 4),
    FlairClass(2, "pervious surface", 2),
    FlairClass(3, "impervious surface", 2),
    FlairClass(4, "bare soil", 1),
    FlairClass(5, "water", 5),
    FlairClass(6, "coniferous", 3),
    FlairClass(7, "deciduous", 3),
    FlairClass(8, "brushwood", 3),
    FlairClass(9, "vineyard", 3),
    FlairClass(10, "herbaceous vegetation", 1),
    FlairClass(11, "agricultural land", 1),
    FlairClass(12, "plowed land", 1),
    FlairClass(13, "swimming pool", 5),
    FlairClass(14, "snow", IGNORED),
    FlairClass(15, "clear cut", 3),
    FlairClass(16, "mixed", 2),
    FlairClass(17, "ligneous", 2),
    FlairClass(18, "greenhouse", 4),
    FlairClass(19, "other", 4),
)


def flair_lookup_table() -> np.ndarray:
    """A 256-entry ``uint8`` table from FLAIR code to semantic code.

    Entries for codes outside 1–19 hold 255 (not a semantic code), so a lookup
    of an invalid code is detectable.
    """
    lut = np.full(256, 255, dtype=np.uint8)
    for c in FLAIR_CLASSES:
        lut[c.code] = c.semantic
    return lut


def flair_to_semantic(mask: np.ndarray) -> np.ndarray:
    """Map a FLAIR mask (codes 1–19) to semantic codes 0–5.

    Parameters
    ----------
    mask : ndarray of int, any shape
        FLAIR class codes.

    Returns
    -------
    ndarray of uint8, same shape
        Semantic codes (0 for snow).

    Raises
    ------
    InputError
        If the mask holds codes outside 1–19.
    """
    m = np.asarray(mask)
    if m.size and (int(m.min()) < 1 or int(m.max()) > 19):
        bad = np.unique(m[(m < 1) | (m > 19)])
        raise InputError(f"FLAIR mask codes must lie in 1–19; found {bad[:10].tolist()}")
    out: np.ndarray = flair_lookup_table()[m.astype(np.intp)]
    return out
