#!/usr/bin/env bash
# Run every benchmark one after another (never in parallel: the machine has 2 cores) and collect their JSON
# lines into bench/out/results.jsonl (overwritten; each run is also appended to bench/out/history.jsonl).
#
#   bench/run_all.sh            # full runs (~4 min)
#   bench/run_all.sh --quick    # short smoke runs (~40 s)
#   PYTHON=/path/to/python bench/run_all.sh
set -u
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(dirname "$here")"
py="${PYTHON:-/work/venv/bin/python}"
out="$here/out"
mkdir -p "$out"
tmp="$(mktemp "$out/.results.XXXXXX")"
trap 'rm -f "$tmp"' EXIT
failed=0
benches=(plan_throw delta_plan cold_cycle loop_work paced_loop sim_throughput sweep landing_detect tactile_track rtde_loop egm_loop record_sustained
         view_convert)
for b in "${benches[@]}"; do
    echo "== $b $*" >&2
    start=$(date +%s)
    if ! line="$(cd "$repo" && "$py" "$here/$b.py" "$@")"; then
        echo "!! $b failed" >&2
        failed=1
        continue
    fi
    if [ "$(printf '%s\n' "$line" | wc -l)" -ne 1 ] || ! printf '%s' "$line" | "$py" -c 'import json,sys; json.loads(sys.stdin.read())'; then
        echo "!! $b did not print exactly one JSON line" >&2
        failed=1
        continue
    fi
    printf '%s\n' "$line" >> "$tmp"
    echo "   $b done in $(( $(date +%s) - start )) s" >&2
done
cp "$tmp" "$out/results.jsonl"
cat "$tmp" >> "$out/history.jsonl"
echo "results: $out/results.jsonl" >&2
exit $failed
