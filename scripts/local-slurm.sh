#!/usr/bin/env bash
# A real single-node Slurm cluster on localhost, for the sweep tests and for trying `vigor sweep
# --launcher slurm` on one machine: Debian's slurm-wlm with munge, controller and node daemon here.
#
#   sudo scripts/local-slurm.sh start    # install (apt) if needed, configure, start; waits until the node is up
#   sudo scripts/local-slurm.sh stop     # stop the daemons this script started (their PIDs, not their names)
#   scripts/local-slurm.sh status        # sinfo
#
# Needs root (apt-get, /etc/slurm, the daemons). No accounting database: job states come from squeue and
# the controller; requeue is enabled so that preempted jobs come back.
set -euo pipefail

command=${1:-start}
state=${LOCAL_SLURM_STATE:-/var/spool/slurm-local}  # (overridable for tests)
conf=/etc/slurm/slurm.conf
# The PIDs of the daemons this script started: `stop` ends those and nothing else, so on a machine that
# is a node of a real cluster (or runs its own munged) it never stops the cluster's daemons.
pids=$state/pids

install() {
    if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge >/dev/null || {
            apt-get update -q >/dev/null
            DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge >/dev/null
        }
    fi
}

configure() {
    local node cpus memory
    node=$(hostname -s)
    cpus=$(nproc)
    memory=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 1024 ))
    mkdir -p /etc/slurm "$state/ctld" "$state/d" "$pids" /var/log/slurm /run/munge /var/lib/munge /var/log/munge
    cat > "$conf" <<CONF
ClusterName=vigor-local
SlurmctldHost=$node(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$state/ctld
SlurmdSpoolDir=$state/d
SlurmctldPidFile=$pids/slurmctld.pid
SlurmdPidFile=$pids/slurmd.pid
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU_Memory
SchedulerType=sched/backfill
MpiDefault=none
JobRequeue=1
ReturnToService=2
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
KillWait=30
MinJobAge=3600
SlurmctldTimeout=30
SlurmdTimeout=30
NodeName=$node NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$memory State=UNKNOWN
PartitionName=local Nodes=$node Default=YES MaxTime=INFINITE State=UP
CONF
    if [ ! -s /etc/munge/munge.key ]; then
        mkdir -p /etc/munge
        dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
    fi
    chown -R munge:munge /etc/munge /var/lib/munge /var/log/munge /run/munge 2>/dev/null || true
    chmod 400 /etc/munge/munge.key
}

# ours NAME: whether the PID recorded for daemon NAME is alive and is that daemon
ours() {
    local pid
    pid=$(cat "$pids/$1.pid" 2>/dev/null) || return 1
    [ -n "$pid" ] && [ "$(cat "/proc/$pid/comm" 2>/dev/null)" = "$1" ]
}

start() {
    if ! ours slurmctld && command -v scontrol >/dev/null && timeout 5 scontrol ping 2>/dev/null | grep -q UP; then
        echo "local-slurm: a Slurm controller already answers here (scontrol ping); not starting another" >&2
        exit 1
    fi
    install
    configure
    if ! pgrep -x munged >/dev/null; then  # another munged (the machine's own) is used as it is
        runuser -u munge -- munged 2>/dev/null || munged --force
        pgrep -nx munged > "$pids/munged.pid"
    fi
    ours slurmctld || slurmctld  # each writes its PID to $pids (slurm.conf)
    ours slurmd || slurmd
    for _ in $(seq 60); do
        if sinfo -h -o %T 2>/dev/null | grep -qE '^(idle|mixed|allocated)'; then
            sinfo
            return 0
        fi
        sleep 1
    done
    echo "local-slurm: the node did not come up; see /var/log/slurm/" >&2
    exit 1
}

stop() {
    local name pid
    for name in slurmd slurmctld munged; do
        if ours "$name"; then
            pid=$(cat "$pids/$name.pid")
            kill "$pid" 2>/dev/null || true
            for _ in $(seq 30); do kill -0 "$pid" 2>/dev/null || break; sleep 0.2; done
        fi
        rm -f "$pids/$name.pid"
    done
}

case "$command" in
    start) start ;;
    stop) stop ;;
    status) sinfo ;;
    *) echo "usage: $0 start|stop|status" >&2; exit 2 ;;
esac
