#!/usr/bin/env bash
# Start a scratch PostgreSQL server for hemotwin's tests and print its admin URL.
#
#   export HEMOTWIN_TEST_POSTGRES=$(bash scripts/postgres.sh)
#   cargo test --release        # every store-backed test now runs on PostgreSQL
#
# Installs Debian's postgresql package if no server binaries are found, creates a
# cluster in $PGDATA_DIR (default /tmp/hemotwin-pg, wiped first) owned by the
# `postgres` user (initdb refuses root), listening on 127.0.0.1:$PGPORT (default 55432)
# with trust authentication, and stops any server left there by an earlier run.
# Stop it with: pg_ctl -D "$PGDATA_DIR" stop (as the postgres user).
set -euo pipefail
PGPORT=${PGPORT:-55432}
PGDATA_DIR=${PGDATA_DIR:-/tmp/hemotwin-pg}

bindir() {
  for d in /usr/lib/postgresql/*/bin; do
    if [ -x "$d/initdb" ]; then echo "$d"; return 0; fi
  done
  return 1
}

if ! BIN=$(bindir); then
  echo "installing PostgreSQL from Debian's packages" >&2
  start=$(date +%s)
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >&2
  apt-get install -y -qq postgresql >&2
  echo "PostgreSQL installed in $(( $(date +%s) - start )) s" >&2
  BIN=$(bindir)
fi

as_postgres() {
  if [ "$(id -u)" = 0 ]; then
    su postgres -s /bin/bash -c "$*"
  else
    bash -c "$*"
  fi
}

if [ -f "$PGDATA_DIR/postmaster.pid" ]; then
  as_postgres "'$BIN/pg_ctl' -D '$PGDATA_DIR' -m immediate stop" >&2 || true
fi
rm -rf "$PGDATA_DIR"
mkdir -p "$PGDATA_DIR"
[ "$(id -u)" = 0 ] && chown postgres "$PGDATA_DIR"
as_postgres "'$BIN/initdb' -D '$PGDATA_DIR' -U postgres --auth=trust --no-sync -E UTF8 --locale=C" >/dev/null
# Settings for a scratch server: no fsync (its data is thrown away; PGDURABLE=1 keeps
# PostgreSQL's durable defaults, for benchmarks), enough connections for the test
# suite's parallel tests (each opens a pool of up to 8).
if [ "${PGDURABLE:-0}" = 1 ]; then
  SCRATCH=""
else
  SCRATCH="-c fsync=off -c synchronous_commit=off -c full_page_writes=off"
fi
as_postgres "'$BIN/pg_ctl' -D '$PGDATA_DIR' -l '$PGDATA_DIR/server.log' -w \
  -o \"-p $PGPORT -k '$PGDATA_DIR' -c listen_addresses=127.0.0.1 $SCRATCH \
       -c max_connections=400\" start" >&2
echo "postgres://postgres@127.0.0.1:$PGPORT/postgres"
