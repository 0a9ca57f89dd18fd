"""s-plane pole map as inline SVG (the report's Figures 9-10), for an HTML panel.

The real axis is drawn on a symmetric-log scale so controller poles near -1 and observer
poles near -100 are both readable.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

W, H, PAD = 320, 200, 28


def _x(re: float, span: float) -> float:
    # symmetric log: 0 at the right edge, -span at the left
    v = math.log10(1 + abs(re)) * (1 if re >= 0 else -1)
    lo = -math.log10(1 + span)
    return PAD + (v - lo) / (0.15 - lo) * (W - 2 * PAD)


def _y(im: float, span: float) -> float:
    return H / 2 - im / span * (H / 2 - PAD)


def pole_map_svg(groups: Sequence[tuple[str, str, Sequence[Sequence[float]]]]) -> str:
    """SVG of pole groups ``(label, colour, [[re, im], ...])``: x for the first, o for the rest."""
    pts = [p for _, _, ps in groups for p in ps]
    re_span = max([abs(p[0]) for p in pts] + [1.0]) * 1.3
    im_span = max([abs(p[1]) for p in pts] + [1.0]) * 1.3
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="100%" viewBox="0 0 {W} {H}" '
           'style="background:#fafafa;font:10px sans-serif">']
    x0 = _x(0.0, re_span)
    out.append(f'<line x1="{PAD}" y1="{H / 2}" x2="{W - PAD}" y2="{H / 2}" stroke="#999"/>')
    out.append(f'<line x1="{x0:.1f}" y1="{PAD / 2}" x2="{x0:.1f}" y2="{H - PAD / 2}" stroke="#999"/>')
    decade = 1.0
    while decade <= re_span:
        xt = _x(-decade, re_span)
        out.append(f'<line x1="{xt:.1f}" y1="{H / 2 - 3}" x2="{xt:.1f}" y2="{H / 2 + 3}" stroke="#999"/>')
        out.append(f'<text x="{xt:.1f}" y="{H / 2 + 14}" text-anchor="middle">-{decade:g}</text>')
        decade *= 10
    out.append(f'<text x="{x0 + 4:.1f}" y="{PAD / 2 + 8}">Im {im_span / 1.3:.3g}</text>')
    out.append(f'<text x="{W - PAD}" y="{H - 4}" text-anchor="end">Re (log scale)</text>')
    for gi, (label, colour, ps) in enumerate(groups):
        for re, im in ps:
            x, y = _x(re, re_span), _y(im, im_span)
            if gi == 0:
                out.append(f'<path d="M{x - 4:.1f},{y - 4:.1f}L{x + 4:.1f},{y + 4:.1f}M{x - 4:.1f},{y + 4:.1f}'
                           f'L{x + 4:.1f},{y - 4:.1f}" stroke="{colour}" stroke-width="2"/>')
            else:
                out.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="4" fill="none" stroke="{colour}" stroke-width="2"/>')
        out.append(f'<text x="{PAD + 4}" y="{14 + 12 * gi}" fill="{colour}">{"x" if gi == 0 else "o"} {label}</text>')
    out.append("</svg>")
    return "".join(out)
