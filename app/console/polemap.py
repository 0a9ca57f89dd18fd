"""s-plane pole map as inline SVG (the report's Figures 9-10), for an HTML panel.

Linear axes through the origin, the stable half plane (Re < 0) shaded; x marks the first
group (the closed loop), o the others (observers). Ticks are round numbers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

W, H, PAD = 320, 200, 24


def nice_step(span: float, ticks: int = 4) -> float:
    """A round tick spacing (1, 2 or 5 times a power of ten) for about ``ticks`` ticks over ``span``."""
    raw = max(span, 1e-12) / ticks
    mag = 10 ** math.floor(math.log10(raw))
    return next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)


def pole_map_svg(groups: Sequence[tuple[str, str, Sequence[Sequence[float]]]]) -> str:
    """SVG of pole groups ``(label, colour, [[re, im], ...])`` on linear axes [rad/s]."""
    pts = [(float(p[0]), float(p[1])) for _, _, ps in groups for p in ps
           if len(p) == 2 and all(math.isfinite(v) for v in p)]
    re_lo = min([p[0] for p in pts] + [-1.0]) * 1.15
    re_hi = max(max([p[0] for p in pts] + [0.0]) * 1.15, 0.12 * abs(re_lo))
    im_span = max([abs(p[1]) for p in pts] + [0.1 * abs(re_lo), 0.5]) * 1.3

    def x(re: float) -> float:
        return PAD + (re - re_lo) / (re_hi - re_lo) * (W - 2 * PAD)

    def y(im: float) -> float:
        return H / 2 - im / im_span * (H / 2 - PAD)

    x0 = x(0.0)
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="100%" viewBox="0 0 {W} {H}" '
           'style="background:#fafafa;font:10px sans-serif" data-axes="linear">',
           f'<rect data-region="stable" x="{PAD}" y="{PAD / 2}" width="{x0 - PAD:.1f}" height="{H - PAD:.1f}" '
           'fill="#e6f4ea"/>',
           f'<text x="{PAD + 3}" y="{PAD / 2 + 10}" fill="#1e8e3e">stable (Re &lt; 0)</text>',
           f'<line x1="{PAD}" y1="{H / 2}" x2="{W - PAD}" y2="{H / 2}" stroke="#999"/>',
           f'<line x1="{x0:.1f}" y1="{PAD / 2}" x2="{x0:.1f}" y2="{H - PAD / 2}" stroke="#999"/>']
    step = nice_step(re_hi - re_lo)
    k = math.ceil(re_lo / step)
    while k * step <= re_hi:
        v = k * step
        xt = x(v)
        out.append(f'<line x1="{xt:.1f}" y1="{H / 2 - 3}" x2="{xt:.1f}" y2="{H / 2 + 3}" stroke="#999"/>')
        if k != 0:
            out.append(f'<text x="{xt:.1f}" y="{H / 2 + 14}" text-anchor="middle">{v:g}</text>')
        k += 1
    out.append(f'<text x="{x0 + 4:.1f}" y="{PAD / 2 + 8}">Im ±{im_span / 1.3:.3g}</text>')
    out.append(f'<text x="{W - PAD}" y="{H - 4}" text-anchor="end">Re [rad/s]</text>')
    for gi, (label, colour, ps) in enumerate(groups):
        for p in ps:
            if len(p) != 2 or not all(math.isfinite(float(v)) for v in p):
                continue
            px, py = x(float(p[0])), y(float(p[1]))
            if gi == 0:
                out.append(f'<path d="M{px - 4:.1f},{py - 4:.1f}L{px + 4:.1f},{py + 4:.1f}M{px - 4:.1f},{py + 4:.1f}'
                           f'L{px + 4:.1f},{py - 4:.1f}" stroke="{colour}" stroke-width="2"/>')
            else:
                out.append(f'<circle cx="{px:.1f}" cy="{py:.1f}" r="4" fill="none" stroke="{colour}" '
                           'stroke-width="2"/>')
        out.append(f'<text x="{W - PAD}" y="{14 + 12 * gi}" text-anchor="end" fill="{colour}">'
                   f'{"x" if gi == 0 else "o"} {label}</text>')
    out.append("</svg>")
    return "".join(out)
