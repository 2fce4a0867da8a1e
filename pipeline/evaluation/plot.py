"""Plots of an APE/RPE result: error over time and the xy path coloured by error.

matplotlib is imported here only, with the Agg backend, so that scoring never pays for it."""

from __future__ import annotations

from pathlib import Path

from lidarbench.pipeline.evaluation.api import ApeResult, RpeResult


def plot_errors(result: ApeResult | RpeResult, metric: str, out: str | Path) -> Path:
    """Write a two-panel PNG (or any format matplotlib infers from the suffix) and return its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    t = result.stamps - result.stamps[0]
    if isinstance(result, RpeResult):
        path_xy = result.est_positions[result.pair_index[1], :2]
    else:
        path_xy = result.est_positions[:, :2]
    label = f"{metric.upper()} {result.pose_relation.value} ({result.unit})"
    fig, (ax_t, ax_xy) = plt.subplots(1, 2, figsize=(13, 5))
    ax_t.plot(t, result.errors, lw=0.8, color="tab:blue")
    for name, style in (("rmse", "-"), ("mean", "--"), ("median", ":")):
        ax_t.axhline(result.stats[name], color="tab:red", ls=style, lw=0.8, label=f"{name} {result.stats[name]:.4f}")
    ax_t.set_xlabel("time from first match (s)")
    ax_t.set_ylabel(label)
    ax_t.legend(loc="upper right")
    ax_t.grid(alpha=0.3)
    ax_xy.plot(result.ref_positions[:, 0], result.ref_positions[:, 1], color="0.6", lw=1, label="reference")
    sc = ax_xy.scatter(path_xy[:, 0], path_xy[:, 1], c=result.errors, s=3, cmap="viridis", label="estimate")
    fig.colorbar(sc, ax=ax_xy, label=label)
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.set_xlabel("x (m)")
    ax_xy.set_ylabel("y (m)")
    ax_xy.legend(loc="best")
    ax_xy.grid(alpha=0.3)
    fig.suptitle(f"{label}, {result.alignment.method.value} alignment, {result.matched} matched poses")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
