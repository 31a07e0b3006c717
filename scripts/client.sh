#!/usr/bin/env bash
# The typed contract, proven by a client: generates a Python client from openapi.yaml
# with openapi-python-client (PyPI; any warning fails, so a schema the generator cannot
# type breaks CI), starts the release binary on a scratch database and runs the
# README's quick start through that client (tests/contract/quickstart_client.py).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install --quiet --disable-pip-version-check 'openapi-python-client==0.29.*' 2>&1 \
    | grep -v 'WARNING: Running pip as' || true
cargo build --release --quiet
source scripts/lib.sh
port=${HEMOTWIN_CLIENT_PORT:-18182}
openapi-python-client generate --path openapi.yaml --meta none --fail-on-warning \
    --config tests/contract/openapi-python-client.yaml \
    --output-path "$scratch/client/hemotwin_client" >"$scratch/generate.log" 2>&1 \
    || { cat "$scratch/generate.log"; echo "client: openapi-python-client could not generate a client"; exit 1; }
serve_scratch client "$port"
PYTHONPATH="$scratch/client" python3 tests/contract/quickstart_client.py \
    "$api" "$scratch/admin.key" docs/example-visit.json
