#!/usr/bin/env bash
# Polling benchmark: one participant with 20 visits × 2 models (the example visit on 20
# days), then oha (crates.io: `cargo install oha --locked`) at 32 connections for 10 s
# on each tracking view, as a dashboard polls them: plain GETs (200) and GETs with the
# ETag of the last answer (304). Prints requests/s and latency percentiles per view.
set -euo pipefail
cd "$(dirname "$0")/.."
command -v oha >/dev/null || { echo "needs oha: cargo install oha --locked"; exit 1; }
cargo build --release --quiet
source scripts/lib.sh
port=${HEMOTWIN_BENCH_PORT:-18282}
seconds=${HEMOTWIN_BENCH_SECONDS:-10}
serve_scratch bench "$port" --write-rate 1000
key=$(cat "$scratch/admin.key")
auth="Authorization: Bearer $key"
curl -fs -H "$auth" -H 'Content-Type: application/json' \
    -d '{"external_id": "bench-1", "sex": "female", "birth_year": 1968, "height_cm": 165}' \
    "$api/v1/participants" >/dev/null
for day in $(seq -w 1 20); do
    python3 -c "import json,sys; v=json.load(open('docs/example-visit.json')); v['measured_on']='2026-03-$day'; json.dump(v, sys.stdout)" \
        | curl -fs -H "$auth" -H 'Content-Type: application/json' -d @- \
            "$api/v1/participants/1/measurements" >/dev/null
done
for _ in $(seq 600); do
    left=$(curl -fs -H "$auth" "$api/v1/jobs?state=queued&limit=500" | grep -o '"id"' | wc -l || true)
    running=$(curl -fs -H "$auth" "$api/v1/jobs?state=running&limit=500" | grep -o '"id"' | wc -l || true)
    [ "$left" -eq 0 ] && [ "$running" -eq 0 ] && break
    sleep 0.5
done
done_jobs=$(curl -fs -H "$auth" "$api/v1/jobs?state=succeeded&limit=500" | grep -o '"state":"succeeded"' | wc -l || true)
echo "fitted: $done_jobs of 40 jobs succeeded"
for view in history changes trend.svg; do
    url="$api/v1/participants/1/$view"
    tag=$(curl -fsI -H "$auth" "$url" | tr -d '\r' | awk -F': ' 'tolower($1)=="etag"{print $2}')
    bytes=$(curl -fs -H "$auth" "$url" | wc -c)
    for mode in 200 304; do
        extra=()
        [ "$mode" = 304 ] && extra=(-H "If-None-Match: $tag")
        oha -z "${seconds}s" -c 32 --no-tui --output-format json -H "$auth" "${extra[@]}" "$url" \
            >"$scratch/oha.json"
        python3 - "$view" "$mode" "$bytes" "$scratch/oha.json" <<'PY'
import json, sys
view, mode, size, path = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
r = json.load(open(path))
s, p = r["summary"], r["latencyPercentiles"]
codes = r.get("statusCodeDistribution", {})
print(f"{view:10s} {mode}: {s['requestsPerSec']:8.0f} req/s  p50 {p['p50']*1e3:6.2f} ms  "
      f"p99 {p['p99']*1e3:6.2f} ms  ({size} B body, status {codes})")
PY
    done
done
