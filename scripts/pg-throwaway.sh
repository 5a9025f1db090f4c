#!/usr/bin/env bash
# A throwaway PostgreSQL server for the tests, in a folder of its own on a free port.
#   pg-throwaway.sh start DIR   -> prints the SQLAlchemy URL of a fresh database
#   pg-throwaway.sh stop DIR
# As root the server runs as the `postgres` user (initdb refuses root); otherwise as the
# caller. Nothing is installed here: scripts/test-deps.sh does that.
set -euo pipefail
cmd=${1:?start or stop}
dir=${2:?folder}
bin=$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -1)
[ -n "$bin" ] || { echo "pg-throwaway: PostgreSQL is not installed (scripts/test-deps.sh)" >&2; exit 3; }
as() {
    if [ "$(id -u)" -eq 0 ]; then runuser -u postgres -- "$@"; else "$@"; fi
}
case "$cmd" in
start)
    mkdir -p "$dir"
    if [ "$(id -u)" -eq 0 ]; then
        id postgres >/dev/null 2>&1 || useradd --system --no-create-home postgres
        # postgres must reach DIR: its parent folders need to be traversable
        runuser -u postgres -- test -x "$(dirname "$dir")" \
            || { echo "pg-throwaway: user postgres cannot reach $dir" >&2; exit 4; }
        chown postgres "$dir"
        chmod 700 "$dir"
    fi
    as "$bin/initdb" -D "$dir/data" -A trust -U tagorder --no-sync -E UTF8 >"$dir/initdb.log" 2>&1 \
        || { cat "$dir/initdb.log" >&2; exit 4; }
    port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
    as "$bin/pg_ctl" -D "$dir/data" -l "$dir/server.log" -w -t 60 \
        -o "-p $port -k $dir -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=200" \
        start >/dev/null || { cat "$dir/server.log" >&2; exit 5; }
    as "$bin/createdb" -h 127.0.0.1 -p "$port" -U tagorder tagorder_test
    echo "postgresql+psycopg://tagorder@127.0.0.1:$port/tagorder_test"
    ;;
stop)
    [ -d "$dir/data" ] && as "$bin/pg_ctl" -D "$dir/data" -m immediate -w stop >/dev/null || true
    ;;
*)
    echo "usage: $0 start|stop DIR" >&2; exit 2
    ;;
esac
