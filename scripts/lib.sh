# Shared by the scripts that run the release binary on a scratch database; sourced with
# `cd` at the repository's top. Sourcing makes the scratch directory (`scratch`), and on
# exit the server started here is stopped and the directory removed.

scratch=$(mktemp -d)
server=""
trap 'kill $server 2>/dev/null || true; rm -rf "$scratch"' EXIT

# serve_scratch NAME PORT [FLAG …]: start `hemotwin serve` on $scratch/NAME.db at PORT,
# its first admin key written to $scratch/admin.key and its log to $scratch/serve.log;
# sets `server` (its pid) and `api` (its URL) and returns once /healthz answers.
serve_scratch() {
    local name=$1 port=$2
    shift 2
    ./target/release/hemotwin serve --database-url "sqlite://$scratch/$name.db" \
        --addr "127.0.0.1:$port" --admin-key-file "$scratch/admin.key" "$@" \
        >"$scratch/serve.log" 2>&1 &
    server=$!
    api="http://127.0.0.1:$port"
    for _ in $(seq 50); do
        curl -fs "$api/healthz" >/dev/null && return 0
        sleep 0.2
    done
    echo "the service did not start:"
    cat "$scratch/serve.log"
    return 1
}

# wait_succeeded KEY FILTER COUNT: wait (up to 2 min) until COUNT jobs have succeeded,
# of those `GET /v1/jobs?FILTER` lists (FILTER empty: every job); fails if they do not.
wait_succeeded() {
    local key=$1 query=$2 count=$3 n=0
    for _ in $(seq 600); do
        n=$(curl -fs -H "Authorization: Bearer $key" \
            "$api/v1/jobs?state=succeeded&limit=500${query:+&$query}" \
            | grep -o '"state":"succeeded"' | wc -l || true)
        [ "$n" -ge "$count" ] && return 0
        sleep 0.2
    done
    echo "$n of $count jobs (${query:-all}) succeeded"
    return 1
}
