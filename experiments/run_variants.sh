#!/usr/bin/env bash
# One-thing-changed variants of the paper's protocol (at δ = 20 unless DELTAS says), each
# into its own store under experiments/results/variants/ (a store of its own, so that
# `perp report --latest` on the paper's store never picks a variant's eval). Resumable like
# run_paper.sh.
#
#   bash experiments/run_variants.sh [VARIANT...]    # default: every experiments/variants/*.toml
#   DELTAS="50 10 100" bash experiments/run_variants.sh collision-penalty   # other hold lengths
set -u
cd "$(dirname "$0")/.."
# Every variant trains its own policies: the shipped ones belong to another config.
export PERP_SHIPPED_STORE=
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
            --delta "$delta" --build-missing --jobs 1 --no-progress --artifacts "$store" \
            > "$store/logs/eval-d$delta.out" 2> "$store/logs/eval-d$delta.err"
        echo "variant=$variant delta=$delta rc=$? wall_s=$(( $(date +%s) - start ))" \
            >> "$store/logs/lanes.log"
    done
done
