"""The report's figures as PNG files: average speed against δ, time–space diagrams, training
curves.

Figures are drawn on a bare ``matplotlib.figure.Figure`` (the Agg canvas, no pyplot), so
nothing here touches matplotlib's global backend or keeps figures alive. PNGs are written
without the "Software" metadata entry, which carries the matplotlib version: the same inputs
give the same bytes.

Inputs are the summary from ``tables.summarize``, the trajectories table of the eval stage
(policy, delta, step, vehicle, position, speed, is_ego) with its rollouts table, and the
training curves of the policy artifacts (iteration, mean_ego_speed, mean_episode_reward, and
for a PCP trial). Nothing here simulates or opens the artifact store. Each function returns
the figure it saved, so that a caller (a test) can read its titles.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import NullLocator

from perp_cli.names import UNLEARNED_POLICIES
from perp_cli.report.tables import display_name, policy_rank

POLICY_COLORS: dict[str, str] = {
    "human": "black",
    "osl": "tab:gray",
    "fs": "tab:brown",
    "pi": "tab:purple",
    "pcp": "tab:blue",
    "vrp": "tab:orange",
    "tarp": "tab:green",
    "perp": "tab:red",
}

LEVEL_POLICIES: tuple[str, ...] = ("human", "osl")
"""Baselines whose behaviour does not depend on δ (no advice; the constant OSL advice): drawn
as one level, the mean of their per-δ means, rather than a line along δ."""

SPEED_COLORMAP = "RdYlGn"
"""Red for stopped, green for free flow: the convention of traffic time–space diagrams."""

_PNG_METADATA = {"Software": None}


def _save(figure: Figure, path: Path) -> None:
    """PNG with a 256-colour palette: a time–space diagram of 40 cars is a few hundred KB
    instead of ~3 MB in RGBA, which matters for the results shipped in the repository."""
    import io

    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", metadata=_PNG_METADATA)
    buffer.seek(0)
    with Image.open(buffer) as image:
        image.convert("RGB").quantize(colors=256, dither=Image.Dither.NONE).save(
            path, format="PNG", optimize=True
        )


def speed_vs_delta(
    summary: pd.DataFrame,
    path: Path,
    optimal_speed: float | None = None,
    step_length: float = 0.1,
) -> Figure:
    """Average speed against hold length, one line per policy with its CI as error bars.

    No advice and OSL do not depend on δ, so each is drawn as one level (the mean of its per-δ
    means), as is the Optimal speed v_eq when given; the wave dampers are dashed lines.
    """
    if summary.empty:
        raise ValueError("speed_vs_delta needs a summary with at least one (policy, δ) row")
    figure = Figure(figsize=(6.4, 4.2), dpi=150, layout="constrained")
    axes = figure.add_subplot()
    policies = sorted(set(summary["policy"]), key=policy_rank)
    learned = [policy for policy in policies if policy not in LEVEL_POLICIES]
    deltas = sorted(int(delta) for delta in set(summary["delta"]))
    for index, policy in enumerate(learned):
        rows = summary.loc[summary["policy"] == policy].sort_values("delta")
        # Dodge the policies a little along the (log) δ axis so error bars do not overlap.
        dodge = 1.0 + 0.035 * (index - (len(learned) - 1) / 2)
        mean = rows["avg_speed_mean"].to_numpy(dtype=float)
        below = np.nan_to_num(mean - rows["avg_speed_ci_low"].to_numpy(dtype=float))
        above = np.nan_to_num(rows["avg_speed_ci_high"].to_numpy(dtype=float) - mean)
        axes.errorbar(
            rows["delta"].to_numpy(dtype=float) * dodge,
            mean,
            yerr=np.vstack([np.clip(below, 0, None), np.clip(above, 0, None)]),
            marker="o",
            markersize=4,
            capsize=3,
            linewidth=1.2,
            linestyle="--" if policy in UNLEARNED_POLICIES else "-",
            color=POLICY_COLORS.get(policy),
            label=display_name(policy),
        )
    for policy, style in zip(LEVEL_POLICIES, ("-.", "--"), strict=True):
        if policy not in policies:
            continue
        means = summary.loc[summary["policy"] == policy, "avg_speed_mean"].astype(float)
        means = means[np.isfinite(means)]
        if not means.empty:
            level = float(means.mean())
            axes.axhline(
                level,
                color=POLICY_COLORS[policy],
                linestyle=style,
                label=f"{display_name(policy)} ({level:.3f})",
            )
    if optimal_speed is not None:
        axes.axhline(
            optimal_speed, color="black", linestyle=":", label=f"Optimal ({optimal_speed:.3f})"
        )
    axes.set_xscale("log")
    axes.xaxis.set_minor_locator(NullLocator())
    axes.set_xticks(deltas, [str(delta) for delta in deltas])
    if len(deltas) == 1:
        axes.set_xlim(deltas[0] / 1.5, deltas[0] * 1.5)
    axes.set_xlabel(f"hold length δ (steps of {step_length:g} s)")
    axes.set_ylabel("average speed (m/s)")
    confidence = float(summary["confidence"].iloc[0]) if "confidence" in summary else 0.95
    axes.set_title(f"Average speed by hold length ({confidence * 100:g}% CI)")
    axes.grid(True, alpha=0.3)
    axes.legend(fontsize="small")
    _save(figure, path)
    return figure


def speed_vs_advised(summary: pd.DataFrame, path: Path, optimal_speed: float | None) -> Figure:
    """Average speed against the number of advised cars k (``penetration_summary``'s
    summary), one line per policy with its CI as error bars, and the Optimal speed."""
    if summary.empty:
        raise ValueError("speed_vs_advised needs a summary with at least one (policy, k) row")
    figure = Figure(figsize=(6.4, 4.2), dpi=150, layout="constrained")
    axes = figure.add_subplot()
    counts = sorted(int(k) for k in set(summary["advised"]))
    for policy in sorted(set(summary["policy"]), key=policy_rank):
        rows = summary.loc[summary["policy"] == policy].sort_values("advised")
        mean = rows["avg_speed_mean"].to_numpy(dtype=float)
        below = np.nan_to_num(mean - rows["avg_speed_ci_low"].to_numpy(dtype=float))
        above = np.nan_to_num(rows["avg_speed_ci_high"].to_numpy(dtype=float) - mean)
        axes.errorbar(
            rows["advised"].to_numpy(dtype=float),
            mean,
            yerr=np.vstack([np.clip(below, 0, None), np.clip(above, 0, None)]),
            marker="o", markersize=4, capsize=3, linewidth=1.2,
            linestyle="--" if policy in UNLEARNED_POLICIES else "-",
            color=POLICY_COLORS.get(policy), label=display_name(policy),
        )  # fmt: skip
    if optimal_speed is not None:
        axes.axhline(
            optimal_speed, color="black", linestyle=":", label=f"Optimal ({optimal_speed:.3f})"
        )
    axes.set_xscale("log", base=2)
    axes.xaxis.set_minor_locator(NullLocator())
    axes.set_xticks(counts, [str(k) for k in counts])
    axes.set_xlabel("advised cars k")
    axes.set_ylabel("average speed (m/s)")
    axes.set_title("Average speed by the number of advised cars (95% CI)")
    axes.grid(True, alpha=0.3)
    axes.legend(fontsize="small")
    _save(figure, path)
    return figure


def headroom_heatmap(gains: pd.DataFrame, path: Path, drivers: list[str], title: str) -> Figure:
    """Each advice's gain over no advice (``report.headroom.headroom_gains``) as a heatmap
    of driver cell × advised cars k, one panel per advice, the gain written in each cell
    (an asterisk where its CI excludes 0; grey, with its crashes, where no pair was left
    without a collision). Diverging colours centred on 0, one scale for
    every panel, so a colour means the same gain everywhere; the scale spans the largest
    gain both ways, so a large loss (OSL under a driver with a trait) is clipped to the
    darkest red rather than washing out the gains."""
    from matplotlib import colormaps
    from matplotlib.colors import TwoSlopeNorm

    if gains.empty:
        raise ValueError("headroom_heatmap needs at least one gain")
    policies = sorted(set(gains["policy"]), key=policy_rank)
    counts = sorted(int(k) for k in set(gains["advised"]))
    finite = gains["mean_diff"].to_numpy(dtype=float)
    reach = max([*finite[np.isfinite(finite)], 0.05])
    norm = TwoSlopeNorm(vcenter=0.0, vmin=-reach, vmax=reach)
    figure = Figure(
        figsize=(2.6 + 1.1 * len(counts) * len(policies), 1.6 + 0.42 * len(drivers)),
        dpi=150, layout="constrained",
    )  # fmt: skip
    panels = figure.subplots(1, len(policies), sharey=True, squeeze=False)[0]
    image = None
    for axes, policy in zip(panels, policies, strict=True):
        grid = np.full((len(drivers), len(counts)), np.nan)
        marks = np.full(grid.shape, "", dtype=object)
        crashes = np.full(grid.shape, "", dtype=object)
        for r in gains.loc[gains["policy"] == policy].to_dict("records"):
            if r["driver"] not in drivers:
                continue
            i, j = drivers.index(r["driver"]), counts.index(int(r["advised"]))
            grid[i, j] = r["mean_diff"]
            crashes[i, j] = f"{r['collisions']}/{r['n_rollouts']}\ncrashed"
            low, high = r["ci_low"], r["ci_high"]
            marks[i, j] = "*" if (low == low and low > 0) or (high == high and high < 0) else ""
        cmap = colormaps["RdBu"].with_extremes(bad="0.85")
        image = axes.imshow(grid, cmap=cmap, norm=norm, aspect="auto")
        for (i, j), value in np.ndenumerate(grid):
            if value != value:  # no pair left, or no such cell
                if crashes[i, j]:
                    axes.text(j, i, crashes[i, j], ha="center", va="center", fontsize="xx-small")
            else:
                dark = abs(norm(value) - 0.5) > 0.35  # white text on the darkest cells
                axes.text(j, i, f"{value:+.2f}{marks[i, j]}", ha="center", va="center",
                          fontsize="x-small", color="white" if dark else "black")  # fmt: skip
        axes.set_xticks(range(len(counts)), [f"k={k}" for k in counts])
        axes.set_yticks(range(len(drivers)), drivers)
        axes.set_title(display_name(policy), fontsize="small")
    figure.colorbar(image, ax=list(panels), label="m/s", extend="both")
    figure.suptitle(title, fontsize="small")
    _save(figure, path)
    return figure


def _break_at_wraps(
    time: np.ndarray, position: np.ndarray, circumference: float
) -> tuple[np.ndarray, np.ndarray]:
    """Insert NaN where a vehicle passes the ring's origin so its line does not jump across."""
    wraps = np.flatnonzero(np.diff(position) < -circumference / 2) + 1
    return (
        np.insert(time.astype(float), wraps, np.nan),
        np.insert(position.astype(float), wraps, np.nan),
    )


def time_space(
    trajectories: pd.DataFrame,
    path: Path,
    circumference: float,
    title: str,
    step_length: float = 0.1,
    delta: int | None = None,
    max_points_per_panel: int = 60_000,
    advised: tuple[int, ...] = (),
) -> Figure:
    """Time–space diagram, one panel per policy (and lane, on several lanes): ring position
    against time, coloured by speed.

    With several advised cars, ``advised`` holds the vehicle indices of the ones after the
    ego: each is drawn as a thin black line too, so the diagram marks every advised car.

    Stop-and-go waves show as red bands moving backwards (down the position axis) over time.
    The ego's trace is drawn in black at full resolution; the other vehicles are sampled every
    k-th step so a panel holds at most ``max_points_per_panel`` points. ``delta`` picks the
    hold length when the table holds several. ``title`` should say which rollout it is
    (``time_space_title``): the trajectories table does not.
    """
    frame = trajectories
    if delta is None:
        deltas = sorted(set(frame["delta"]))
        if len(deltas) > 1:
            raise ValueError(f"trajectories hold several hold lengths {deltas}: pass delta")
    else:
        frame = frame.loc[frame["delta"] == delta]
    if frame.empty:
        raise ValueError("time_space needs at least one trajectory row")
    policies = sorted(set(frame["policy"]), key=policy_rank)
    max_speed = float(frame["speed"].max())
    vmax = max_speed if math.isfinite(max_speed) and max_speed > 0 else 1.0
    # Several lanes: a panel per policy and lane, each car in its lane at each sample.
    lanes = sorted({int(x) for x in frame["lane"]}) if "lane" in frame.columns else [None]
    cells = [(policy, lane) for policy in policies for lane in lanes]

    figure = Figure(figsize=(10, 1.2 + 2.4 * len(cells)), dpi=90, layout="constrained")
    panels = figure.subplots(len(cells), 1, sharex=True, squeeze=False)[:, 0]
    scatter = None
    for axes, (policy, lane) in zip(panels, cells, strict=True):
        part = frame.loc[frame["policy"] == policy]
        if lane is not None:
            part = part.loc[part["lane"] == lane]
        ego_mask = part["is_ego"].astype(bool).to_numpy()
        others = part.loc[~ego_mask]
        steps = others["step"].to_numpy()
        stride = max(1, math.ceil(len(others) / max_points_per_panel))
        if stride > 1:
            others = others.loc[(steps - steps.min()) % stride == 0]
        scatter = axes.scatter(
            others["step"].to_numpy(dtype=float) * step_length,
            others["position"].to_numpy(dtype=float),
            c=others["speed"].to_numpy(dtype=float),
            cmap=SPEED_COLORMAP,
            vmin=0.0,
            vmax=vmax,
            s=1.5,
            linewidths=0,
            rasterized=True,
        )
        for index, vehicle in enumerate(advised):
            car = part.loc[part["vehicle"] == vehicle].sort_values("step")
            time, position = _break_at_wraps(
                car["step"].to_numpy() * step_length, car["position"].to_numpy(), circumference
            )
            label = "other advised cars" if index == 0 else None
            axes.plot(time, position, color="black", linewidth=0.6, linestyle="--", label=label)
        _draw_ego(axes, part.loc[ego_mask].sort_values("step"), lane, step_length, circumference)
        axes.set_ylim(0.0, circumference)
        axes.set_ylabel("position (m)")
        name = display_name(policy) + ("" if lane is None else f", lane {lane}")
        axes.set_title(name, loc="left", fontsize="medium")
    panels[-1].set_xlabel("time after warm-up (s)")
    if scatter is not None:
        figure.colorbar(scatter, ax=list(panels), label="speed (m/s)", shrink=0.9)
    figure.suptitle(title)
    _save(figure, path)
    return figure


def _draw_ego(axes, ego: pd.DataFrame, lane: int | None, step_length: float, ring: float):
    """The ego's trace in black: a line on one lane; points on a lane panel, which the ego
    enters and leaves."""
    if ego.empty:
        return
    if lane is not None:
        seconds = ego["step"].to_numpy(dtype=float) * step_length
        axes.scatter(seconds, ego["position"].to_numpy(), color="black", s=2, label="ego")
    else:
        time, position = _break_at_wraps(
            ego["step"].to_numpy() * step_length, ego["position"].to_numpy(), ring
        )
        axes.plot(time, position, color="black", linewidth=1.1, label="ego")
    axes.legend(loc="upper right", fontsize="small", framealpha=0.8)


def time_space_title(delta: int, rollout: int, rollouts: pd.DataFrame | None = None) -> str:
    """ "Time–space diagram, δ = 20: rollout 0 (episode seed 123, driver trait −5 m/s)".

    ``rollouts`` is the eval's rollouts table (rollout, seed, trait_mu per policy): every
    policy runs rollout i on the same seed with the same driver, so one seed and trait name
    the diagram; should they differ between policies, all are listed.
    """
    title = f"Time–space diagram, δ = {delta}: rollout {rollout}"
    if rollouts is None or not {"rollout", "seed", "trait_mu"} <= set(rollouts.columns):
        return title
    rows = rollouts.loc[rollouts["rollout"] == rollout]
    if "delta" in rows.columns:
        rows = rows.loc[rows["delta"] == delta]
    if rows.empty:
        return title
    seeds = sorted({int(seed) for seed in rows["seed"]})
    traits = sorted({float(mu) for mu in rows["trait_mu"]})
    seed_text = ", ".join(str(seed) for seed in seeds)
    trait_text = ", ".join(f"{mu:+g}".replace("-", "−") for mu in traits)
    plural = "s" if len(seeds) > 1 else ""
    return f"{title} (episode seed{plural} {seed_text}, driver trait {trait_text} m/s)"


def training_curves(
    curves: dict[str, pd.DataFrame],
    path: Path,
    delta: int | None = None,
    kept_trials: dict[str, int] | None = None,
) -> Figure:
    """Mean ego speed per training iteration, one line per policy in ``curves``.

    Each frame has ``iteration`` and ``mean_ego_speed`` (and ``mean_episode_reward``, not
    drawn: the rewards of PCP and the residuals are on different scales). A PCP trained as
    several trials has a ``trial`` column: the trial kept (``kept_trials[policy]``, else the
    last) is drawn in full, the others faintly, so the choice among them shows.
    """
    if not curves:
        raise ValueError("training_curves needs at least one policy's curve")
    kept_trials = kept_trials or {}
    figure = Figure(figsize=(6.4, 4.2), dpi=150, layout="constrained")
    axes = figure.add_subplot()
    for policy in sorted(curves, key=policy_rank):
        curve = curves[policy]
        color = POLICY_COLORS.get(policy)
        name = display_name(policy)
        if "trial" in curve.columns and curve["trial"].nunique() > 1:
            trials = sorted(int(t) for t in curve["trial"].unique())
            kept = kept_trials.get(policy, trials[-1])
            for trial in trials:
                part = curve.loc[curve["trial"] == trial].sort_values("iteration")
                is_kept = trial == kept
                axes.plot(
                    part["iteration"].to_numpy(dtype=float),
                    part["mean_ego_speed"].to_numpy(dtype=float),
                    color=color,
                    linewidth=1.3 if is_kept else 0.8,
                    alpha=1.0 if is_kept else 0.3,
                    label=f"{name} (trial {trial}, kept)" if is_kept else None,
                )
            continue
        part = curve.sort_values("iteration")
        axes.plot(
            part["iteration"].to_numpy(dtype=float),
            part["mean_ego_speed"].to_numpy(dtype=float),
            color=color,
            linewidth=1.3,
            label=name,
        )
    axes.set_xlabel("training iteration")
    axes.set_ylabel("mean ego speed (m/s)")
    where = f" at δ = {delta}" if delta is not None else ""
    axes.set_title(f"Training curves{where}: mean ego speed per iteration")
    axes.grid(True, alpha=0.3)
    axes.legend(fontsize="small")
    _save(figure, path)
    return figure
