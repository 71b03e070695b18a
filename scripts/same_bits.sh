#!/usr/bin/env bash
# Runs every shipped example with one pdfem binary and keeps the outputs that must not
# change under a refactor: final.csv, history.csv, the pictures and summary.json less
# its wall times.
#
#   scripts/same_bits.sh BIN OUTDIR [THREADS]     # run the examples into OUTDIR/NAME
#   scripts/same_bits.sh --compare A B            # compare two such folders, file by file
#
# A renovation that keeps the bits runs it with the old binary and the new one (on 1 and
# 2 threads) and compares: every file must be identical.
set -euo pipefail
if [ "${1:-}" = "--compare" ]; then
  a=$2 b=$3 bad=0 n=0
  for f in $(cd "$a" && find . -type f | sort); do
    n=$((n + 1))
    if ! cmp -s "$a/$f" "$b/$f"; then echo "DIFFERS: $f"; bad=$((bad + 1)); fi
  done
  echo "$n files compared, $bad differ"
  [ "$bad" -eq 0 ]
  exit
fi
bin=$(realpath "$1") out=$2 threads=${3:-2}
cd "$(dirname "$0")/.."
mkdir -p "$out"
for case in examples/*.toml; do
  name=$(basename "$case" .toml)
  dir=$(mktemp -d)
  "$bin" run "$case" --out "$dir/run" --threads "$threads" >/dev/null 2>"$dir/err" || {
    echo "$name: exit $? ($(tail -1 "$dir/err"))"
  }
  mkdir -p "$out/$name"
  for f in final.csv history.csv $(cd "$dir/run" 2>/dev/null && ls *.png 2>/dev/null); do
    [ -f "$dir/run/$f" ] && cp "$dir/run/$f" "$out/$name/$f"
  done
  # Wall times and the thread count are the only keys that may change between runs.
  [ -f "$dir/run/summary.json" ] &&
    grep -vE '"[a-z_]*wall[a-z_]*"|"threads"' "$dir/run/summary.json" \
      >"$out/$name/summary.json"
  rm -rf "$dir"
  echo "$name done"
done
