#!/usr/bin/env bash
# The contract check: starts the release binary on a scratch database and runs
# schemathesis (PyPI) with every check against its openapi.yaml; any failure fails.
# Revoking keys runs last and alone: the fuzzer would revoke its own key.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install --quiet --disable-pip-version-check 'schemathesis==4.32.*' 2>&1 \
    | grep -v 'WARNING: Running pip as' || true
cargo build --release --quiet
source scripts/lib.sh
port=${HEMOTWIN_CONTRACT_PORT:-18181}
serve_scratch contract "$port" --write-rate 100000 --worker-threads 1 --webhook-allow-private
key=$(cat "$scratch/admin.key")
# Two webhooks: 1 hears only failures (none come; it is the fuzzer's boundary id, which
# DELETE takes), 2 every success, so its deliveries (from 1 on) are there to be read and
# retried. Their receiver is not listening: the deliveries stay pending.
for events in '["fit.failed"]' '["fit.succeeded", "profile.succeeded", "posterior.succeeded", "analysis.succeeded"]'; do
    curl -fs -H "Authorization: Bearer $key" -H 'Content-Type: application/json' \
        -d "{\"url\": \"http://127.0.0.1:9/hook\", \"events\": $events}" \
        "$api/v1/webhooks" >/dev/null
done
# Fitted visits first, so the fit routes are fuzzed against a stored fit (id 1).
# Participant 1 has no data: the fuzzer's boundary id, sent to DELETE and PATCH, takes
# it instead of the one with visits (2).
curl -fs -H "Authorization: Bearer $key" -H 'Content-Type: application/json' \
    -d '{"external_id": "contract-0", "sex": "male", "birth_year": 1970, "height_cm": 180}' \
    "$api/v1/participants" >/dev/null
curl -fs -H "Authorization: Bearer $key" -H 'Content-Type: application/json' \
    -d '{"external_id": "contract-1", "sex": "female", "birth_year": 1968, "height_cm": 165, "cohort": "contract"}' \
    "$api/v1/participants" >/dev/null
# Two visits (the example and the same a month later), so changes have a pair.
curl -fs -H "Authorization: Bearer $key" -H 'Content-Type: application/json' \
    -d @docs/example-visit.json "$api/v1/participants/2/measurements" >/dev/null
sed 's/"measured_on": "2026-01-05"/"measured_on": "2026-02-05"/' docs/example-visit.json \
    | curl -fs -H "Authorization: Bearer $key" -H 'Content-Type: application/json' \
        -d @- "$api/v1/participants/2/measurements" >/dev/null
wait_succeeded "$key" kind=fit 4 || { echo "contract: the seed visits were not fitted"; exit 1; }
# Fit 1's profiles and posterior and a small sensitivity study (job 7), so their bodies
# are checked against their schemas.
for what in fits/1/profiles fits/1/posterior; do
    curl -fs -H "Authorization: Bearer $key" -H 'Content-Type: application/json' -d '{}' \
        "$api/v1/$what" >/dev/null
done
curl -fs -H "Authorization: Bearer $key" -H 'Content-Type: application/json' \
    -d '{"model": "open", "samples": 16, "bootstrap": 10}' "$api/v1/analyses/sensitivity" >/dev/null
wait_succeeded "$key" "" 7 \
    || { echo "contract: the seed profiles, posterior and study did not succeed"; exit 1; }
config=tests/contract/schemathesis.toml
run() {
    schemathesis --config-file "$config" run "http://127.0.0.1:$port/openapi.yaml" \
        -H "Authorization: Bearer $key" --checks all --seed 1 --no-color "$@"
}
# DELETE /v1/jobs/{id} cancels a job, which stays readable with state `cancelled` (the
# record of what ran, as openapi.yaml says), so the stateful read-after-delete check
# (use_after_free) cannot hold for jobs, and schemathesis applies it to every operation
# of a run alike. The full run leaves it out; a second stateful run over the resources
# a DELETE removes (participants with their measurements, analyses) keeps it.
run --exclude-path '/v1/keys/{id}' --exclude-checks use_after_free
# The fuzzed posterior requests may leave long sampler runs queued (8 chains of 10 000
# iterations on the closed loop); cancel what is left, so that the stateful run's
# analyses are run, not left queued behind them.
for state in queued running; do
    for id in $(curl -fs -H "Authorization: Bearer $key" "$api/v1/jobs?state=$state&limit=100" \
        | grep -o '"id":[0-9]*' | cut -d: -f2); do
        curl -fs -X DELETE -H "Authorization: Bearer $key" "$api/v1/jobs/$id" >/dev/null || true
    done
done
run --include-path-regex '^/v1/(participants|measurements|analyses)' --phases stateful
run --include-name 'DELETE /v1/keys/{id}' --phases examples,coverage,fuzzing
echo "contract: schemathesis found 0 failures"
