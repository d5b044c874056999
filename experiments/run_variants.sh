#!/usr/bin/env bash
# One-thing-changed variants of the paper's protocol (at δ = 20 unless DELTAS says), each
# into its own store under experiments/results/variants/ (a store of its own, so that
# reading a variant's results never needs --mixed). Resumable like run_paper.py. A variant's
# DTI is trained on its own δ's dataset only (`dti.deltas`), not on all five: a variant at
# one δ would otherwise train PCPs for every δ.
#
#   bash experiments/run_variants.sh [VARIANT...]    # default: every experiments/variants/*.toml
#   DELTAS="50 10 100" bash experiments/run_variants.sh collision-penalty   # other hold lengths
set -u
cd "$(dirname "$0")/.."
variants=("$@")
if [ ${#variants[@]} -eq 0 ]; then
    for file in experiments/variants/*.toml; do variants+=("$(basename "$file" .toml)"); done
fi
for variant in "${variants[@]}"; do
    store=experiments/results/variants/$variant
    mkdir -p "$store/logs"
    for delta in ${DELTAS:-20}; do
        start=$(date +%s)
        perp eval --config experiments/paper.toml --config "experiments/variants/$variant.toml" \
            --delta "$delta" --set "dti.deltas=[$delta]" --build-missing --jobs 1 --no-progress \
            --no-shipped --artifacts "$store" \
            > "$store/logs/eval-d$delta.out" 2> "$store/logs/eval-d$delta.err"
        echo "variant=$variant delta=$delta rc=$? wall_s=$(( $(date +%s) - start ))" \
            >> "$store/logs/lanes.log"
    done
done
