#!/usr/bin/env bash
# A short run of every fuzz target from its committed seeds (fuzz/corpus/TARGET), SECONDS
# each (default 10): what CI runs. New inputs go to a temporary folder, never to the seeds.
# Usage: fuzz/smoke.sh [SECONDS]
set -euo pipefail
cd "$(dirname "$0")"
secs=${1:-10}
export RUSTC_BOOTSTRAP=1
cargo fuzz build -O
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
failed=()
for t in $(cargo fuzz list); do
  mkdir -p "$work/$t"
  echo "== fuzz $t (${secs} s)"
  status=0
  cargo fuzz run -O "$t" "$work/$t" "corpus/$t" -- \
    -max_total_time="$secs" -rss_limit_mb=2048 -malloc_limit_mb=1024 -timeout=20 \
    -artifact_prefix="$work/$t-" -print_final_stats=1 > "$work/$t.log" 2>&1 || status=$?
  grep -E '^(stat::number_of_executed_units|SUMMARY)' "$work/$t.log" || true
  if [ "$status" -ne 0 ]; then
    # The panic or sanitizer report, and the input that caused it.
    grep -E -A3 "panicked|ERROR: libFuzzer|ERROR: AddressSanitizer|Test unit written|Base64" \
      "$work/$t.log" | head -40 >&2
    failed+=("$t")
  fi
done
if [ "${#failed[@]}" -ne 0 ]; then
  echo "fuzz targets failed: ${failed[*]} (rerun one: cargo fuzz run -O TARGET)" >&2
  exit 1
fi
