"""The telemetry tick burnt into a frame: a strip of black and white cells a screenshot can be read back from.

The strip spans the frame's full width and its top :data:`STRIP_HEIGHT` of the height, in
:data:`CELLS` equal cells: a black start cell, a white reference cell, the 32 bits of ``seq``
(most significant first, black = 1), an odd-parity cell and a white end cell. Positions are
fractions of the frame, so a frame scaled in a browser (and JPEG- or VP8-compressed) reads back
the same; the reader samples each cell's middle half and thresholds halfway between the start
(black) and reference (white) cells.
"""

from __future__ import annotations

import numpy as np

BITS = 32
CELLS = BITS + 4
STRIP_HEIGHT = 0.08          # of the frame height
MIN_CONTRAST = 60.0          # grey levels between the black and white reference cells


def cells(seq: int) -> list[int]:
    """The strip's cells for ``seq`` (1 = black), start and reference cells included."""
    if not 0 <= seq < 2**BITS:
        raise ValueError(f"seq must fit in {BITS} bits, got {seq}")
    bits = [(seq >> (BITS - 1 - i)) & 1 for i in range(BITS)]
    parity = 1 - (sum(bits) % 2)           # the cells' black count (bits + parity) is odd
    return [1, 0, *bits, parity, 0]


def burn(rgb: np.ndarray, seq: int) -> None:
    """Draw the strip of ``seq`` into ``rgb`` (H x W x 3, uint8) in place."""
    h, w = rgb.shape[:2]
    sh = max(4, int(round(h * STRIP_HEIGHT)))
    edges = np.linspace(0, w, CELLS + 1).round().astype(int)
    for i, c in enumerate(cells(seq)):
        rgb[:sh, edges[i]:edges[i + 1]] = 0 if c else 255


def read(rgb: np.ndarray) -> int | None:
    """The ``seq`` in a frame (H x W x 3 or H x W), or None when no valid strip is there."""
    img = np.asarray(rgb, dtype=float)
    grey = img.mean(axis=2) if img.ndim == 3 else img
    h, w = grey.shape
    sh = h * STRIP_HEIGHT
    y0, y1 = int(sh * 0.25), max(int(sh * 0.75), int(sh * 0.25) + 1)
    edges = np.linspace(0, w, CELLS + 1)
    levels = []
    for i in range(CELLS):
        a, b = edges[i], edges[i + 1]
        x0, x1 = int(a + (b - a) * 0.25), max(int(a + (b - a) * 0.75), int(a + (b - a) * 0.25) + 1)
        levels.append(float(grey[y0:y1, x0:x1].mean()))
    black, white = levels[0], levels[1]
    if white - black < MIN_CONTRAST:
        return None
    mid = (black + white) / 2
    got = [1 if v < mid else 0 for v in levels]
    if got[-1] != 0 or sum(got[2:2 + BITS + 1]) % 2 != 1:
        return None
    return int("".join(map(str, got[2:2 + BITS])), 2)
