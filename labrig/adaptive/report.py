"""What an adaptive run chose, for people: the sequence table and the figure of sigma(k3)/k3
and sigma(mu)/mu against the number of points and the bench time (docs/adaptive.md)."""

from __future__ import annotations

import html
import math
import os
from pathlib import Path

import pandas as pd

__all__ = ["sequence_lines", "draw_sigma_figure", "write_adaptive_figures"]

_HOW = {0: "criterion", 1: "coarse", 2: "explore"}


def _pct(x: float) -> str:
    return "" if not math.isfinite(x) else f"{100 * x:.3g} %"


def sequence_lines(points: pd.DataFrame, key: str) -> list[str]:
    """The points in the order chosen: setting (the column ``key``, N or Hz), how it was
    chosen, the criterion per second, sigma(k3)/k3 and sigma(mu)/mu when it was chosen, the
    bench time after it (clock and model)."""
    label = key.removesuffix("_target_n") + " N" if key.endswith("_n") else \
        key.removesuffix("_hz") + " Hz"
    head = (f"{'#':>3} {label:>12} {'dir':>4} {'how':<9} {'crit/s':>9} "
            f"{'s(k3)/k3':>9} {'s(mu)/mu':>9} {'bench s':>8} {'model s':>8}")
    lines = [head]
    for i, r in enumerate(points.to_dict("records")):
        how = _HOW.get(int(r["adaptive_coarse"]), "?")
        crit = r["criterion_per_s"]
        direction = f"{int(r['direction']):+d}" if "direction" in r else ""
        lines.append(f"{i + 1:>3} {r[key]:>12.4g} {direction:>4} {how:<9} "
                     f"{'' if not math.isfinite(crit) else f'{crit:.3g}':>9} "
                     f"{_pct(r['sigma_rel_k3']):>9} {_pct(r['sigma_rel_mu']):>9} "
                     f"{r['bench_time_s']:>8.1f} {r['bench_time_model_s']:>8.0f}")
    return lines


def draw_sigma_figure(points: pd.DataFrame, path: str | os.PathLike[str], title: str = ""
                      ) -> Path:
    """sigma(k3)/k3 and sigma(mu)/mu (as each point was chosen) against the number of points
    and the modelled bench time, as a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = range(1, len(points) + 1)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), sharey=True)
    for name, label in (("sigma_rel_k3", "σ(k3)/k3"), ("sigma_rel_mu", "σ(μ)/μ")):
        y = 100 * points[name].to_numpy(float)
        axes[0].semilogy(list(n), y, "o-", label=label)
        axes[1].semilogy(points["bench_time_model_s"].to_numpy(float) / 60.0, y, "o-",
                         label=label)
    axes[0].set_xlabel("points (in the order chosen)")
    axes[1].set_xlabel("bench time, model (min)")
    axes[0].set_ylabel("relative 1σ before the point (%)")
    axes[0].legend()
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def write_adaptive_figures(archive_path: str | os.PathLike[str],
                           out_dir: str | os.PathLike[str]) -> list[Path]:
    """One figure per adaptive run of the archive in ``out_dir`` (``<run>-adaptive.png``);
    when ``out_dir/index.html`` exists (the report), a section "Adaptive runs" before its end
    links each figure with the run's points in the order chosen and why it stopped."""
    from labrig import store
    from labrig.adaptive.protocols import adaptive_spec, is_adaptive
    from labrig.runner.protocol import protocol_class

    out = []
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    with store.open(archive_path, "r") as archive:
        runs = [(r.name, r.protocol, r.points, str(dict(r.summary).get("adaptive_stop", "")))
                for r in archive.runs if is_adaptive(r.parameters) and len(r.points)]
    parts = []
    for name, protocol, points, stop in runs:
        figure = draw_sigma_figure(points, Path(out_dir) / f"{name}-adaptive.png",
                                   f"{name} {protocol} (adaptive)")
        out.append(figure)
        spec = adaptive_spec(protocol_class(protocol))
        table = "\n".join(sequence_lines(points, str(spec.target))) if spec else ""
        parts.append(f'<h3>{html.escape(name)} {html.escape(protocol)}</h3>\n'
                     f'<p><a href="{figure.name}"><img src="{figure.name}" width="720" '
                     f'alt="sigma against points and bench time, {html.escape(name)}"></a></p>'
                     f"\n<p>Points in the order chosen (σ before each point; bench time after "
                     f"it, clock and model):</p>\n<pre>{html.escape(table)}</pre>"
                     + (f"\n<p>Stopped: {html.escape(stop)}</p>" if stop else ""))
    index = Path(out_dir) / "index.html"
    if parts and index.exists():
        page = index.read_text(encoding="utf-8")
        section = ('<section id="adaptive"><h2>Adaptive runs</h2>\n<p>σ(k3)/k3 and σ(μ)/μ '
                   "of the loop's estimate against the number of points and the modelled bench "
                   "time (docs/adaptive.md).</p>\n" + "\n".join(parts) + "</section>\n")
        if '<section id="adaptive">' not in page:
            end = page.rfind("</body>")
            page = page[:end] + section + page[end:] if end >= 0 else page + section
            index.write_text(page, encoding="utf-8")
    return out
