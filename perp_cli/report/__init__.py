"""Tables and figures of an evaluation: the paper's four tables with confidence intervals.

``tables`` aggregates the per-rollout table of ``perp eval`` (means, stds, bootstrap CIs,
paired differences to PCP); ``render`` lays those out as the paper's tables and writes them as
rich text, markdown, LaTeX, CSV or JSON; ``figures`` draws the PNGs; ``paper`` holds the
paper's own numbers, printed beside ours and never used as ours. The package reads data frames
only: it never simulates and never touches the artifact store.
"""
