#!/usr/bin/env bash
# `pdfem check`'s run-time estimate against the measured run, for every shipped example:
#
#   scripts/check_estimates.sh [BIN] [THREADS]
#
# Prints one row per example: the estimate (s), the run's wall_s from summary.json, and
# their ratio; docs/reliability.md has the last table. Runs every example once (about
# five minutes on two cores).
set -eu
bin=${1:-target/release/pdfem}
threads=${2:-2}
work=$(mktemp -d)
printf '| example | estimated (s) | measured (s) | measured / estimated |\n|---|---|---|---|\n'
for ex in examples/*.toml; do
    name=$(basename "$ex" .toml)
    est=$("$bin" check --json "$ex" 2>/dev/null | python3 -c 'import json, sys; print(json.load(sys.stdin)["estimated_run_s"])')
    "$bin" run "$ex" --out "$work/$name" --quiet --threads "$threads" >/dev/null 2>&1 || true
    wall=$(python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["wall_s"])' "$work/$name/summary.json" 2>/dev/null || echo nan)
    python3 -c 'import sys; e, w = float(sys.argv[2]), float(sys.argv[3]); print(f"| {sys.argv[1]} | {e:.2f} | {w:.2f} | {w / e:.2f} |")' "$name" "$est" "$wall"
done
rm -rf "$work"
