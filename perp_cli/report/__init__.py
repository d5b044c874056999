"""Tables and figures of an evaluation: the paper's four tables with confidence intervals.

``tables`` aggregates the per-rollout table of ``perp eval`` (means, stds, bootstrap CIs from
``intervals``, paired differences); ``builders`` orders the paper's tables, built by
``delta_tables`` and ``paired_tables``, and ``formats`` (with ``latex`` and ``html``) writes
them as rich text, markdown, LaTeX, CSV, JSON or HTML (``render`` gathers the public names);
``figures`` draws the PNGs; ``paper`` holds the paper's own numbers, printed beside ours and
never used as ours. What each metric is called, which way it is better and how it prints is
``names.ROLLOUT_METRICS``. The package reads data frames only: it never simulates and
never touches the artifact store.
"""
