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
for t in $(cargo fuzz list); do
  mkdir -p "$work/$t"
  echo "== fuzz $t (${secs} s)"
  cargo fuzz run -O "$t" "$work/$t" "corpus/$t" -- \
    -max_total_time="$secs" -rss_limit_mb=2048 -malloc_limit_mb=1024 -timeout=20 \
    -artifact_prefix="$work/" -print_final_stats=1 2>&1 |
    grep -E '^(stat::number_of_executed_units|==[0-9]+==|SUMMARY|thread .* panicked)' || true
  # cargo fuzz exits non-zero on a crash; pipefail would hide it behind grep: check again.
  if ls "$work"/crash-* "$work"/oom-* "$work"/timeout-* >/dev/null 2>&1; then
    echo "fuzz target $t failed: see the artifact above (rerun: cargo fuzz run -O $t)" >&2
    exit 1
  fi
done
