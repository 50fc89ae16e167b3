#!/usr/bin/env bash
# A one-node SLURM cluster on this machine, for trying and testing `hydra/launcher=slurm`.
#
#   sudo scripts/slurm-local.sh start    # install (Debian packages) if missing, start munged, slurmctld, slurmd
#   eval "$(scripts/slurm-local.sh env)" # SLURM_CONF for sbatch/srun/squeue in this shell
#   scripts/slurm-local.sh status
#   sudo scripts/slurm-local.sh stop     # cancel jobs, stop the daemons by their PID files
#
# Needs root (the daemons run as root or munge) and, to install, apt-get. There is no service manager
# here, so the daemons are started by hand. The node is called `localhost` (slurmd -N localhost) so the
# cluster does not depend on the machine's host name. Every start gets fresh state, spool and log
# folders under $MOTORSWEEP_SLURM_DIR (default /tmp/motorsweep-slurm): a stale job queue from an earlier
# run would otherwise come back. No accounting daemon: `sacct` does not work, and motorsweep's slurm
# launcher falls back to squeue for job states (finished jobs stay listed for MinJobAge seconds).
set -euo pipefail

DIR="${MOTORSWEEP_SLURM_DIR:-/tmp/motorsweep-slurm}"
CTLD_PORT="${MOTORSWEEP_SLURMCTLD_PORT:-6817}"
SLURMD_PORT="${MOTORSWEEP_SLURMD_PORT:-6818}"
CONF="$DIR/slurm.conf"
RUN="$DIR/run"
MUNGE_PID=/run/munge/munged.pid
PACKAGES=(slurmctld slurmd slurm-client munge)

say() { echo "slurm-local: $*" >&2; }
die() { say "$*"; exit 1; }

need_root() { [[ $(id -u) -eq 0 ]] || die "run as root (the SLURM daemons and munged need it)"; }

install_if_missing() {
    local missing=()
    command -v slurmctld >/dev/null || missing+=(slurmctld)
    command -v slurmd >/dev/null || missing+=(slurmd)
    command -v sbatch >/dev/null || missing+=(slurm-client)
    command -v munged >/dev/null || missing+=(munge)
    ((${#missing[@]} == 0)) && return 0
    command -v apt-get >/dev/null || die "missing ${missing[*]} and no apt-get to install ${PACKAGES[*]}"
    say "installing ${PACKAGES[*]} (apt-get, --no-install-recommends)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${PACKAGES[@]}" >/dev/null
}

pid_alive() { [[ -s "$1" ]] && kill -0 "$(cat "$1")" 2>/dev/null; }

start_munge() {
    if pid_alive "$MUNGE_PID"; then
        say "munged already running (pid $(cat "$MUNGE_PID"))"
        return
    fi
    # munged refuses a key or folders it does not own; /run/munge must exist before it starts.
    [[ -s /etc/munge/munge.key ]] || { mungekey --create --keyfile /etc/munge/munge.key 2>/dev/null \
        || dd if=/dev/urandom of=/etc/munge/munge.key bs=1 count=1024 status=none; }
    mkdir -p /run/munge /var/lib/munge /var/log/munge
    chown munge:munge /etc/munge/munge.key /run/munge /var/lib/munge /var/log/munge
    chmod 0400 /etc/munge/munge.key
    chmod 0755 /run/munge
    runuser -u munge -- munged --pid-file="$MUNGE_PID"
    for _ in $(seq 50); do [[ -S /run/munge/munge.socket.2 ]] && return; sleep 0.1; done
    die "munged did not create its socket; see /var/log/munge/munged.log"
}

write_conf() {
    local cpus mem
    cpus=$(nproc)
    # slurmd -C reports what the node really has; claiming more memory would keep it from registering.
    mem=$(slurmd -C | sed -n 's/.*RealMemory=\([0-9]*\).*/\1/p')
    cat >"$CONF" <<EOF
# Written by scripts/slurm-local.sh start; rewritten on every start.
ClusterName=motorsweep
SlurmctldHost=localhost
SlurmctldPort=$CTLD_PORT
SlurmdPort=$SLURMD_PORT
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$RUN/slurmctld.pid
SlurmdPidFile=$RUN/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
# The simple choice for one node: no cgroups needed.
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
# scancel: SIGTERM, then SIGKILL after KillWait seconds (30 by default; short here for the tests).
KillWait=5
# Finished jobs stay visible to squeue this long (how the launcher sees their state without sacct).
MinJobAge=600
SlurmdTimeout=60
InactiveLimit=0
NodeName=localhost NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=localhost Default=YES MaxTime=INFINITE State=UP
EOF
}

node_state() { SLURM_CONF="$CONF" sinfo -h -n localhost -o %T 2>/dev/null | head -1; }

start() {
    need_root
    if pid_alive "$RUN/slurmctld.pid" || pid_alive "$RUN/slurmd.pid"; then
        die "already running (pid files in $RUN); run: $0 stop"
    fi
    install_if_missing
    rm -rf "$DIR"
    mkdir -p "$DIR"/{state,spool,log,run}
    chmod 0755 "$DIR"
    write_conf
    start_munge
    SLURM_CONF="$CONF" slurmctld -f "$CONF"
    SLURM_CONF="$CONF" slurmd -f "$CONF" -N localhost
    local state=""
    for _ in $(seq 60); do
        state=$(node_state)
        [[ $state == idle ]] && break
        sleep 0.5
    done
    [[ $state == idle ]] || { tail -20 "$DIR/log/slurmctld.log" "$DIR/log/slurmd.log" >&2 || true;
                             die "node localhost is '${state:-not listed}' after 30 s (logs above)"; }
    cat <<EOF
slurm-local: one-node cluster up (node localhost, $(nproc) CPUs, partition debug); state in $DIR
  export SLURM_CONF=$CONF          # or: eval "\$($0 env)"
  srun hostname; sinfo; squeue
  python -m motorsweep -m hydra/launcher=slurm mlflow.tracking_uri=http://127.0.0.1:5000 model=... window=...
  $0 stop                          # when done
EOF
}

stop_pidfile() {  # stop_pidfile NAME FILE: SIGTERM, wait up to 10 s, then SIGKILL
    local name=$1 file=$2 pid
    [[ -s $file ]] || return 0
    pid=$(cat "$file")
    if kill -0 "$pid" 2>/dev/null; then
        kill "$pid" 2>/dev/null || true
        for _ in $(seq 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
        if kill -0 "$pid" 2>/dev/null; then say "$name (pid $pid) ignored SIGTERM; killing"; kill -9 "$pid"; fi
        say "stopped $name (pid $pid)"
    fi
    rm -f "$file"
}

stop() {
    need_root
    if pid_alive "$RUN/slurmctld.pid"; then
        # Jobs first: their processes (slurmstepd and the job) would outlive the daemons.
        SLURM_CONF="$CONF" scancel --full --partition=debug 2>/dev/null || true
        for _ in $(seq 30); do
            [[ -z $(SLURM_CONF="$CONF" squeue -h -t RUNNING,COMPLETING,PENDING 2>/dev/null) ]] && break
            sleep 0.5
        done
    fi
    stop_pidfile slurmd "$RUN/slurmd.pid"
    stop_pidfile slurmctld "$RUN/slurmctld.pid"
    stop_pidfile munged "$MUNGE_PID"
}

status() {
    local up=0
    for name in slurmctld slurmd; do
        if pid_alive "$RUN/$name.pid"; then echo "$name: running (pid $(cat "$RUN/$name.pid"))"; up=1
        else echo "$name: stopped"; fi
    done
    if pid_alive "$MUNGE_PID"; then echo "munged: running (pid $(cat "$MUNGE_PID"))"; else echo "munged: stopped"; fi
    if ((up)); then echo "node localhost: $(node_state)"; SLURM_CONF="$CONF" squeue 2>/dev/null || true; fi
}

case "${1:-}" in
    start) start ;;
    stop) stop ;;
    status) status ;;
    env) echo "export SLURM_CONF=$CONF" ;;
    *) echo "usage: $0 start|stop|status|env" >&2; exit 2 ;;
esac
