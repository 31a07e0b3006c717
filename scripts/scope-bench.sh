#!/usr/bin/env bash
# What a key's scope costs on the most polled route: one participant (cohort `bench`)
# with 10 open-loop visits, then wrk (Debian) at 32 connections for 10 s on its history
# with a read key without scope and one scoped to the cohort, alternately, three rounds
# each. Prints p99 and requests/s per round (docs/performance.md, "Polling").
set -euo pipefail
cd "$(dirname "$0")/.."
command -v wrk >/dev/null || { echo "needs wrk: apt-get install wrk"; exit 1; }
cargo build --release --quiet
source scripts/lib.sh
port=${HEMOTWIN_BENCH_PORT:-18383}
serve_scratch bench "$port" --write-rate 1000
admin=$(cat "$scratch/admin.key")
auth="Authorization: Bearer $admin"
curl -fs -H "$auth" -H 'Content-Type: application/json' \
    -d '{"external_id": "b1", "sex": "female", "birth_year": 1968, "height_cm": 165, "cohort": "bench"}' \
    "$api/v1/participants" >/dev/null
for day in $(seq -w 1 10); do
    python3 -c "import json,sys; v=json.load(open('docs/example-visit.json')); v['measured_on']='2026-03-$day'; v['models']=['open']; json.dump(v, sys.stdout)" \
        | curl -fs -H "$auth" -H 'Content-Type: application/json' -d @- \
            "$api/v1/participants/1/measurements" >/dev/null
done
wait_succeeded "$admin" "" 10
token() {
    curl -fs -H "$auth" -H 'Content-Type: application/json' -d "$1" "$api/v1/keys" \
        | python3 -c 'import json,sys; print(json.load(sys.stdin)["token"])'
}
unscoped=$(token '{"role": "read"}')
scoped=$(token '{"role": "read", "cohorts": ["bench"]}')
for round in 1 2 3; do
    for who in unscoped scoped; do
        wrk -t2 -c32 -d10s --latency -H "Authorization: Bearer ${!who}" \
            "$api/v1/participants/1/history" >"$scratch/wrk.txt"
        echo "$who round $round: p99 $(awk '$1 == "99%" {print $2}' "$scratch/wrk.txt"), \
$(awk '/Requests\/sec/ {print $2}' "$scratch/wrk.txt") req/s"
    done
done
