#!/usr/bin/env bash
# Visits per second on one PostgreSQL store with 1, 2 and 4 worker processes
# (`hemotwin worker`, each with one fit thread per core), and the queue's claim latency
# at 10 000 queued jobs (`hemotwin bench --queue`).
#
#   bash scripts/scale-bench.sh                  # a scratch durable server on :55433
#   HEMOTWIN_BENCH_POSTGRES=postgres://…/postgres bash scripts/scale-bench.sh
#
# For each worker count: a new database, one API replica (`serve --no-worker`),
# $VISITS uploads of docs/example-visit.json (both models: 2 jobs each) queued first,
# then the workers started; the time from their start until the queue is empty gives
# visits per second. A benchmark, not a test: one run, figures to quote with the
# machine's core count (on 2 cores the rate cannot grow past 2 busy processes).
set -euo pipefail
cd "$(dirname "$0")/.."
VISITS=${VISITS:-40}
PORT=${PORT:-18731}
cargo build --release -q
BIN=target/release/hemotwin
if [ -z "${HEMOTWIN_BENCH_POSTGRES:-}" ]; then
  HEMOTWIN_BENCH_POSTGRES=$(PGDURABLE=1 PGPORT=55433 PGDATA_DIR=/tmp/hemotwin-pg-bench bash scripts/postgres.sh)
fi
ADMIN=$HEMOTWIN_BENCH_POSTGRES
SERVER=${ADMIN%/*}
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; }
trap cleanup EXIT

fresh() {
  psql "$ADMIN" -qc "DROP DATABASE IF EXISTS $1" -c "CREATE DATABASE $1" >/dev/null 2>&1
  echo "$SERVER/$1"
}

echo "cores: $(nproc); visits per run: $VISITS (2 jobs each)"
for n in 1 2 4; do
  url=$(fresh "hemotwin_scale_$n")
  rm -f "/tmp/hemotwin-scale-$n.key"
  "$BIN" serve --no-worker --write-rate 10000 --addr "127.0.0.1:$PORT" --database-url "$url" \
    --admin-key-file "/tmp/hemotwin-scale-$n.key" > /tmp/hemotwin-scale-api.log 2>/dev/null &
  pids+=($!)
  until curl -sf "http://127.0.0.1:$PORT/healthz" > /dev/null; do sleep 0.2; done
  key=$(cat "/tmp/hemotwin-scale-$n.key")
  curl -sf -H "Authorization: Bearer $key" -H 'Content-Type: application/json' \
    -d '{"external_id": "P-scale", "sex": "female", "birth_year": 1968, "height_cm": 165}' \
    "http://127.0.0.1:$PORT/v1/participants" > /dev/null
  for _ in $(seq "$VISITS"); do
    curl -sf -H "Authorization: Bearer $key" -H 'Content-Type: application/json' \
      -d @docs/example-visit.json "http://127.0.0.1:$PORT/v1/participants/1/measurements" > /dev/null
  done
  start=$(date +%s.%N)
  workers=()
  for _ in $(seq "$n"); do
    "$BIN" worker --database-url "$url" 2>/dev/null &
    workers+=($!)
    pids+=($!)
  done
  until [ "$(psql "$url" -Atc "SELECT COUNT(*) FROM jobs WHERE state IN ('queued', 'running')")" = 0 ]; do
    sleep 0.05
  done
  end=$(date +%s.%N)
  failed=$(psql "$url" -Atc "SELECT COUNT(*) FROM jobs WHERE state <> 'succeeded'")
  kill "${workers[@]}" "${pids[0]}" 2>/dev/null || true
  wait "${workers[@]}" "${pids[0]}" 2>/dev/null || true
  pids=()
  echo "$n worker process(es): $(echo "$VISITS / ($end - $start)" | bc -l | xargs printf '%.2f') visits/s" \
       "($(echo "$end - $start" | bc -l | xargs printf '%.1f') s for $VISITS visits; $failed jobs not succeeded)"
done

url=$(fresh hemotwin_scale_queue)
"$BIN" bench --queue "$url"
