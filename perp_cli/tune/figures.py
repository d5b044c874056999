"""A tune's figures: Optuna's optimisation history and its parameter importances, drawn
with matplotlib (Optuna's own ``visualization.matplotlib``)."""

from __future__ import annotations

import warnings
from pathlib import Path


def _save(figure, path: Path) -> None:
    # No timestamp or software version in the PNG's metadata: the same search, the same file.
    figure.savefig(path, dpi=110, bbox_inches="tight", metadata={"Software": None})


def plot_history(study, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization.matplotlib import plot_optimization_history

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Optuna marks its matplotlib plots experimental
        axes = plot_optimization_history(study, target_name="fleet speed (m/s)")
    axes.set_title(f"perp tune {study.study_name}: the fleet's speed per trial")
    _save(axes.figure, path)
    plt.close(axes.figure)


def plot_importance(study, path: Path) -> dict[str, float]:
    """fANOVA's importance of each parameter to the score, drawn; with fewer than two
    complete trials, or no parameter that varied, a figure that says so (and no numbers)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna

    importances: dict[str, float] = {}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            importances = optuna.importance.get_param_importances(
                study, evaluator=optuna.importance.FanovaImportanceEvaluator(seed=0)
            )
    except (RuntimeError, ValueError) as exc:  # too few trials, or nothing varied
        reason = str(exc)
    figure, axes = plt.subplots(figsize=(6, 0.5 + 0.4 * max(1, len(importances))))
    if importances:
        names = list(importances)[::-1]
        axes.barh(names, [importances[n] for n in names], color="tab:blue")
        axes.set_xlabel("importance to the fleet's speed (fANOVA)")
    else:
        axes.axis("off")
        axes.text(0.5, 0.5, f"no importances: {reason}", ha="center", va="center", wrap=True)
    axes.set_title(f"perp tune {study.study_name}: parameter importances")
    _save(figure, path)
    plt.close(figure)
    return {name: float(value) for name, value in importances.items()}
