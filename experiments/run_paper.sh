#!/usr/bin/env bash
# The paper's whole protocol on this machine, into the shipped store, resumable: every
# stage is an artifact, so rerunning skips what is done. Two lanes use the two cores:
# lane A does δ = 1 (the costliest, about an hour and a half); lane B does δ = 20 (the
# paper's best), 50, 10 then 100.
#
#   bash experiments/run_paper.sh            # logs in experiments/results/paper/logs/
set -u
cd "$(dirname "$0")/.."
store=experiments/results/paper
mkdir -p "$store/logs"

lane() {
    jobs=$1
    shift
    for delta in "$@"; do
        start=$(date +%s)
        perp eval --config experiments/paper.toml --delta "$delta" --build-missing \
            --jobs "$jobs" --no-progress --artifacts "$store" \
            > "$store/logs/eval-d$delta.out" 2> "$store/logs/eval-d$delta.err"
        echo "delta=$delta rc=$? wall_s=$(( $(date +%s) - start ))" >> "$store/logs/lanes.log"
    done
}

lane 2 1 &             # two rollout processes once lane B has finished
lane 1 20 50 10 100 &
wait
