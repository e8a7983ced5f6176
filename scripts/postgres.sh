#!/usr/bin/env bash
# Throwaway PostgreSQL cluster on 127.0.0.1 for tests, CI and trying the team setup locally.
#
#   bash scripts/postgres.sh start [DIR] [PORT]   # prints the URI: postgresql://postgres@127.0.0.1:PORT/mlflow
#   bash scripts/postgres.sh uri DIR              # the URI of a running cluster
#   bash scripts/postgres.sh stop DIR             # stop it (the folder stays; rm -rf it yourself)
#
# Installs Debian's `postgresql` with apt-get when no server binaries are found (needs root);
# exits 3 when it cannot (not root, no apt, no network), so tests can skip with that reason.
# DIR defaults to a fresh /tmp/robot-pg.XXXXXX; PORT to a free one. Idempotent: `start` on a
# folder whose cluster is already running prints its URI again. The cluster trusts loopback
# connections (no password), listens on 127.0.0.1 only and keeps its socket inside DIR: it is
# for tests, never for a lab's real store (see docs/team.md for that).
# Environment: PG_DB (database name, default mlflow), PG_TIMEOUT (seconds to wait, default 60).
set -euo pipefail

cmd=${1:-start}
DB=${PG_DB:-mlflow}
TIMEOUT=${PG_TIMEOUT:-60}

find_bindir() {
  local d
  if command -v pg_config >/dev/null 2>&1; then
    d=$(pg_config --bindir 2>/dev/null || true)
    if [ -n "$d" ] && [ -x "$d/initdb" ]; then echo "$d"; return 0; fi
  fi
  # Debian keeps the server binaries out of PATH, one folder per major version: take the newest.
  for d in $(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V -r); do
    if [ -x "$d/initdb" ] && [ -x "$d/pg_ctl" ]; then echo "$d"; return 0; fi
  done
  if command -v initdb >/dev/null 2>&1 && command -v pg_ctl >/dev/null 2>&1; then
    dirname "$(command -v initdb)"; return 0
  fi
  return 1
}

install_postgres() {
  if [ "$(id -u)" != 0 ]; then
    echo "postgres.sh: cannot install: PostgreSQL server binaries not found and not root (apt-get install postgresql)" >&2
    exit 3
  fi
  echo "postgres.sh: installing Debian's postgresql" >&2
  export DEBIAN_FRONTEND=noninteractive
  # exit 3: the package could not be had (no network to Debian's mirrors, no apt): callers may skip
  timeout 600 apt-get update -qq >&2 || { echo "postgres.sh: cannot install: apt-get update failed" >&2; exit 3; }
  timeout 900 apt-get install -y -qq --no-install-recommends postgresql >&2 \
    || { echo "postgres.sh: cannot install: apt-get install postgresql failed" >&2; exit 3; }
}

BIN=$(find_bindir || true)
if [ -z "$BIN" ] && [ "$cmd" = start ]; then
  install_postgres
  BIN=$(find_bindir) || { echo "postgres.sh: no initdb after installing postgresql" >&2; exit 2; }
fi

# initdb and postgres refuse to run as root: run them as the `postgres` user (Debian's package
# creates it), else as `nobody`.
as_owner() {
  if [ "$(id -u)" = 0 ]; then
    local user=postgres
    id -u postgres >/dev/null 2>&1 || user=nobody
    runuser -u "$user" -- "$@"
  else
    "$@"
  fi
}

free_port() {
  python3 - <<'EOF'
import socket
s = socket.socket()
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1])
s.close()
EOF
}

is_running() { [ -f "$1/data/postmaster.pid" ] && as_owner "$BIN/pg_ctl" status -D "$1/data" >/dev/null 2>&1; }

print_uri() { echo "postgresql://postgres@127.0.0.1:$(cat "$1/port")/$DB"; }

case "$cmd" in
  start)
    DIR=${2:-}
    if [ -z "$DIR" ]; then DIR=$(mktemp -d /tmp/robot-pg.XXXXXX); fi
    mkdir -p "$DIR"
    DIR=$(cd "$DIR" && pwd)
    if is_running "$DIR"; then print_uri "$DIR"; exit 0; fi
    PORT=${3:-$(cat "$DIR/port" 2>/dev/null || free_port)}
    echo "$PORT" > "$DIR/port"
    if [ "$(id -u)" = 0 ]; then
      owner=postgres; id -u postgres >/dev/null 2>&1 || owner=nobody
      chown "$owner" "$DIR"
      # the server user must be able to reach DIR (mktemp makes it 0700 and root-owned parents may be too)
      chmod 0755 "$DIR"
      if ! runuser -u "$owner" -- test -w "$DIR"; then
        echo "postgres.sh: user $owner cannot enter $DIR (a parent folder is private): pick one under /tmp" >&2
        exit 1
      fi
    fi
    if [ ! -f "$DIR/data/PG_VERSION" ]; then
      rm -rf "$DIR/data"
      as_owner "$BIN/initdb" -D "$DIR/data" -U postgres --auth=trust -E UTF8 --locale=C.UTF-8 \
        >"$DIR/initdb.log" 2>&1 \
        || as_owner "$BIN/initdb" -D "$DIR/data" -U postgres --auth=trust -E UTF8 --no-locale \
          >"$DIR/initdb.log" 2>&1 \
        || { cat "$DIR/initdb.log" >&2; exit 1; }
    fi
    as_owner "$BIN/pg_ctl" start -D "$DIR/data" -l "$DIR/server.log" -w -t "$TIMEOUT" \
      -o "-h 127.0.0.1 -p $PORT -k $DIR -c fsync=off -c full_page_writes=off" >/dev/null \
      || { tail -20 "$DIR/server.log" >&2; exit 1; }
    if ! as_owner "$BIN/psql" -h 127.0.0.1 -p "$PORT" -U postgres -d postgres -tAc \
      "SELECT 1 FROM pg_database WHERE datname = '$DB'" | grep -q 1; then
      as_owner "$BIN/createdb" -h 127.0.0.1 -p "$PORT" -U postgres "$DB"
    fi
    print_uri "$DIR"
    ;;
  uri)
    DIR=${2:?usage: postgres.sh uri DIR}
    is_running "$DIR" || { echo "postgres.sh: no cluster running in $DIR" >&2; exit 1; }
    print_uri "$DIR"
    ;;
  stop)
    DIR=${2:?usage: postgres.sh stop DIR}
    if [ -n "$BIN" ] && is_running "$DIR"; then
      as_owner "$BIN/pg_ctl" stop -D "$DIR/data" -m fast -w -t "$TIMEOUT" >/dev/null
    fi
    ;;
  *)
    echo "usage: postgres.sh start [DIR] [PORT] | uri DIR | stop DIR" >&2
    exit 2
    ;;
esac
