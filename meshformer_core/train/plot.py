"""`meshformer plot RUN_DIR`: loss curves and held-out scores of a run as one small PNG (Pillow
only; no plotting library is needed).

Panels: total loss and each weighted-in term (log scale, moving average), and the held-out F-score
and Chamfer over steps with the visual hull's as a dashed line.
"""

import json
import math
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from meshformer_core.formats import atomic
from meshformer_core.shared.errors import InputError

COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194)]
TERMS = ("loss", "colour_mse", "normal_mse", "occupancy", "sdf", "colour_lpips", "normal_lpips")


def read_metrics(run_dir) -> tuple:
    """(train records, eval records) of a run's metrics.jsonl (a resumed run's repeated steps
    keep their last record)."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        raise InputError(f"no metrics.jsonl in {run_dir}", "give the --out folder of a training run")
    train, evals = {}, {}
    for line in path.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            (train if r.get("kind") == "train" else evals)[r["step"]] = r
    return [train[k] for k in sorted(train)], [evals[k] for k in sorted(evals)]


def _smooth(y: np.ndarray, k: int) -> np.ndarray:
    if len(y) < k or k < 2:
        return y
    return np.convolve(np.pad(y, (k // 2, k - 1 - k // 2), mode="edge"), np.ones(k) / k, "valid")


class _Panel:
    """A plotting area of an image with data -> pixel mapping and axis labels."""

    def __init__(self, draw, box, xs, ys, title, log=False):
        self.draw, self.box, self.log = draw, box, log
        ys = [y for y in ys if y is not None and np.isfinite(y) and (y > 0 or not log)]
        tf = (lambda v: math.log10(v)) if log else (lambda v: v)
        self.tf = tf
        self.x0, self.x1 = min(xs), max(max(xs), min(xs) + 1)
        lo, hi = (min(map(tf, ys)), max(map(tf, ys))) if ys else (0.0, 1.0)
        pad = 0.05 * (hi - lo or 1.0)
        self.y0, self.y1 = lo - pad, hi + pad
        l, t, r, b = box
        draw.rectangle(box, outline=(0, 0, 0))
        draw.text((l, t - 14), title, fill=(0, 0, 0))
        for v in (self.y0, self.y1):
            label = f"{10 ** v:.3g}" if log else f"{v:.3g}"
            draw.text((l - 44, self.py(10 ** v if log else v) - 6), label, fill=(80, 80, 80))
        draw.text((l, b + 2), f"{self.x0:g}", fill=(80, 80, 80))
        draw.text((r - 30, b + 2), f"{self.x1:g}", fill=(80, 80, 80))

    def px(self, x):
        l, _, r, _ = self.box
        return l + (x - self.x0) / (self.x1 - self.x0) * (r - l)

    def py(self, y):
        _, t, _, b = self.box
        return b - (self.tf(y) - self.y0) / (self.y1 - self.y0) * (b - t)

    def line(self, xs, ys, colour, dashed=False):
        """A polyline (dashed: a straight dashed segment between two points)."""
        pts = [(self.px(x), self.py(y)) for x, y in zip(xs, ys)
               if y is not None and np.isfinite(y) and (y > 0 or not self.log)]
        if dashed and len(pts) == 2:
            (xa, ya), (xb, yb) = pts
            for i in range(0, 30, 2):
                self.draw.line([(xa + (xb - xa) * i / 30, ya + (yb - ya) * i / 30),
                                (xa + (xb - xa) * (i + 1) / 30, ya + (yb - ya) * (i + 1) / 30)],
                               fill=colour, width=2)
        elif len(pts) > 1:
            self.draw.line(pts, fill=colour, width=2)
        for p in pts if len(pts) < 40 else []:
            self.draw.ellipse([p[0] - 2, p[1] - 2, p[0] + 2, p[1] + 2], fill=colour)


def plot_run(run_dir, out_path=None) -> Path:
    """Write RUN_DIR/curves.png (or out_path); returns its path."""
    train, evals = read_metrics(run_dir)
    if not train:
        raise InputError(f"{run_dir} has no training steps yet", "wait for the first step")
    out_path = Path(out_path or Path(run_dir) / "curves.png")
    image = Image.new("RGB", (900, 300), (255, 255, 255))
    draw = ImageDraw.Draw(image)
    steps = [r["step"] for r in train]
    terms = [t for t in TERMS if t in train[0]]
    k = max(1, len(train) // 50)
    series = {t: _smooth(np.array([r[t] for r in train], dtype=float), k) for t in terms}
    panel = _Panel(draw, (60, 30, 420, 260), steps, [v for s in series.values() for v in s],
                   "training losses (terms unweighted; loss = weighted sum)", log=True)
    for i, t in enumerate(terms):
        panel.line(steps, series[t], COLOURS[i % len(COLOURS)])
        draw.text((70 + 80 * (i % 4), 265 + 14 * (i // 4)), t, fill=COLOURS[i % len(COLOURS)])
    if evals:
        es = [r["step"] for r in evals]
        for j, (name, box) in enumerate((("fscore", (500, 30, 680, 260)), ("chamfer", (740, 30, 890, 260)))):
            hull = evals[-1]["visual_hull"][name]
            vals = [r[name] for r in evals]
            p = _Panel(draw, box, es, vals + [hull], f"held-out {name}")
            p.line(es, vals, COLOURS[j])
            p.line([es[0], es[-1]] if len(es) > 1 else [es[0], es[0] + 1], [hull, hull], (0, 0, 0), dashed=True)
        draw.text((500, 265), "solid: network   dashed: visual hull", fill=(0, 0, 0))
    with atomic.replaced_file(out_path) as staged:
        image.save(staged, optimize=True)
    return out_path
