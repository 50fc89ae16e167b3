#!/usr/bin/env bash
# An MLflow tracking server on 127.0.0.1 whose backend store is a PostgreSQL database, for sweeps whose
# jobs run in parallel (SLURM): many writers is what a SQLite file on a shared disk does badly.
#
#   sudo scripts/tracking-server.sh start   # install postgresql if missing; fresh database; mlflow server
#   scripts/tracking-server.sh status
#   sudo scripts/tracking-server.sh stop    # stop mlflow server and PostgreSQL by their PID files
#
# Then: python -m motorsweep -m ... mlflow.tracking_uri=http://127.0.0.1:$MOTORSWEEP_MLFLOW_PORT
#
# Needs root (PostgreSQL runs as the `postgres` user) and, to install, apt-get; the MLflow server runs
# from this checkout's .venv (psycopg2 from the `cluster` extra: pip install -e ".[cluster]").
# Every start makes a fresh database and artifact folder under $MOTORSWEEP_TRACKING_DIR (default
# /tmp/motorsweep-tracking): it is a test and trial set-up, not a place to keep results.
set -euo pipefail

DIR="${MOTORSWEEP_TRACKING_DIR:-/tmp/motorsweep-tracking}"
PG_PORT="${MOTORSWEEP_PG_PORT:-55432}"
PORT="${MOTORSWEEP_MLFLOW_PORT:-5055}"
REPO="$(cd "$(dirname "$0")/.." && pwd)"
VENV="${VENV:-$REPO/.venv}"
RUN="$DIR/run"

say() { echo "tracking-server: $*" >&2; }
die() { say "$*"; exit 1; }

pg_bin() {  # the newest server's bin folder (the client package alone leaves one without initdb)
    local initdb
    initdb=$(ls /usr/lib/postgresql/*/bin/initdb 2>/dev/null | sort -V | tail -1)
    [[ -n $initdb ]] && dirname "$initdb"
}

install_if_missing() {
    [[ -n $(pg_bin) ]] && return 0
    command -v apt-get >/dev/null || die "PostgreSQL is not installed and there is no apt-get to install it"
    say "installing postgresql (apt-get, --no-install-recommends)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends postgresql >/dev/null
}

pid_alive() { [[ -s "$1" ]] && kill -0 "$(head -1 "$1")" 2>/dev/null; }

start() {
    [[ $(id -u) -eq 0 ]] || die "run as root (PostgreSQL is started as the postgres user)"
    pid_alive "$RUN/mlflow.pid" && die "already running (pid files in $RUN); run: $0 stop"
    [[ -x $VENV/bin/mlflow ]] || die "no $VENV/bin/mlflow: run make install first"
    "$VENV/bin/python" -c "import psycopg2" 2>/dev/null \
        || die "psycopg2 missing in $VENV: $VENV/bin/pip install -e '.[cluster]'"
    install_if_missing
    trap 'say "start failed; stopping what it started"; stop' ERR
    local bin
    bin=$(pg_bin)
    rm -rf "$DIR"
    mkdir -p "$DIR"/{pgdata,run,log,artifacts}
    chown postgres:postgres "$DIR/pgdata" "$DIR/run" "$DIR/log"
    chmod 0755 "$DIR"
    # trust on 127.0.0.1 only: the database listens nowhere else, and the server is its only client.
    runuser -u postgres -- "$bin/initdb" -D "$DIR/pgdata" -A trust -U postgres >"$DIR/log/initdb.log"
    runuser -u postgres -- "$bin/pg_ctl" -D "$DIR/pgdata" -l "$DIR/log/postgres.log" -w -t 60 start \
        -o "-c listen_addresses=127.0.0.1 -p $PG_PORT -k $DIR/run -c external_pid_file=$RUN/postgres.pid" \
        >/dev/null
    runuser -u postgres -- "$bin/createdb" -h 127.0.0.1 -p "$PG_PORT" mlflow
    # setsid: the server and its workers are one process group, stopped together.
    # MLflow 3 also starts a job runner (huey workers) for its GenAI features; sweeps do not use it.
    MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false setsid "$VENV/bin/mlflow" server --host 127.0.0.1 --port "$PORT" --workers 1 \
        --backend-store-uri "postgresql+psycopg2://postgres@127.0.0.1:$PG_PORT/mlflow" \
        --artifacts-destination "$DIR/artifacts" >"$DIR/log/mlflow.log" 2>&1 </dev/null &
    echo $! >"$RUN/mlflow.pid"
    for _ in $(seq 360); do
        curl -sf "http://127.0.0.1:$PORT/health" >/dev/null 2>&1 && break
        pid_alive "$RUN/mlflow.pid" || { tail -30 "$DIR/log/mlflow.log" >&2; stop; die "mlflow server exited (log above)"; }
        sleep 0.5
    done
    curl -sf "http://127.0.0.1:$PORT/health" >/dev/null \
        || { tail -30 "$DIR/log/mlflow.log" >&2; stop; die "mlflow server did not answer in 180 s (log above)"; }
    cat <<EOF
tracking-server: MLflow server on http://127.0.0.1:$PORT (backend PostgreSQL on 127.0.0.1:$PG_PORT, artifacts in $DIR/artifacts)
  python -m motorsweep -m ... mlflow.tracking_uri=http://127.0.0.1:$PORT
  $0 stop      # when done
EOF
    trap - ERR
}

stop() {
    local pid
    if [[ -s $RUN/mlflow.pid ]]; then
        pid=$(cat "$RUN/mlflow.pid")
        if kill -0 "$pid" 2>/dev/null; then
            kill -- "-$pid" 2>/dev/null || kill "$pid"
            for _ in $(seq 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
            kill -0 "$pid" 2>/dev/null && kill -9 -- "-$pid" 2>/dev/null
            say "stopped mlflow server (pid $pid)"
        fi
        rm -f "$RUN/mlflow.pid"
    fi
    if [[ -s $RUN/postgres.pid ]] && pid_alive "$RUN/postgres.pid"; then
        runuser -u postgres -- "$(pg_bin)/pg_ctl" -D "$DIR/pgdata" -m fast -w -t 30 stop >/dev/null
        say "stopped PostgreSQL"
    fi
}

status() {
    if pid_alive "$RUN/mlflow.pid"; then echo "mlflow server: running (pid $(cat "$RUN/mlflow.pid")) on http://127.0.0.1:$PORT"
    else echo "mlflow server: stopped"; fi
    if pid_alive "$RUN/postgres.pid"; then echo "PostgreSQL: running (pid $(head -1 "$RUN/postgres.pid")) on 127.0.0.1:$PG_PORT"
    else echo "PostgreSQL: stopped"; fi
}

case "${1:-}" in
    start) start ;;
    stop) stop ;;
    status) status ;;
    uri) echo "http://127.0.0.1:$PORT" ;;
    *) echo "usage: $0 start|stop|status|uri" >&2; exit 2 ;;
esac
