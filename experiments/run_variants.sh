#!/usr/bin/env bash
# One-thing-changed variants of the paper's protocol at δ = 20, each into its own store
# under experiments/results/variants/ (a store of its own, so that `perp report --latest`
# on the paper's store never picks a variant's eval). Resumable like run_paper.sh.
#
#   bash experiments/run_variants.sh [VARIANT...]    # default: every experiments/variants/*.toml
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
    start=$(date +%s)
    perp eval --config experiments/paper.toml --config "experiments/variants/$variant.toml" \
        --delta 20 --build-missing --jobs 1 --no-progress --artifacts "$store" \
        > "$store/logs/eval-d20.out" 2> "$store/logs/eval-d20.err"
    echo "variant=$variant rc=$? wall_s=$(( $(date +%s) - start ))" >> "$store/logs/lanes.log"
done
