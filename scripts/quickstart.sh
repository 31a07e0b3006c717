#!/usr/bin/env bash
# Runs the README's quick start exactly as written (the block between the
# `quickstart` markers), then checks that the visit was fitted.
set -euo pipefail
cd "$(dirname "$0")/.."
rm -f hemotwin.db hemotwin.db-wal hemotwin.db-shm
block=$(sed -n '/<!-- quickstart -->/,/<!-- \/quickstart -->/p' README.md | sed '/^<!--/d; /^```/d')
cleanup() {
    pkill -f 'target/release/hemotwin serve' 2>/dev/null || true
    rm -f hemotwin.db hemotwin.db-wal hemotwin.db-shm serve.log
}
trap cleanup EXIT
out=$(bash -euo pipefail -c "$block" 2>/dev/null)
echo "$out" | tail -c 400
echo
echo "$out" | grep -q '"series"' || { echo "quick start: no history returned"; exit 1; }
echo "$out" | grep -q '"r_sys"' || { echo "quick start: the history has no estimate"; exit 1; }
echo "quick start: 1 passed, 0 failed"
