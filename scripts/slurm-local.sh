#!/usr/bin/env bash
# Starts a one-node Slurm on this machine for `rodyn bench --backend slurm` and its test:
# installs Debian's slurm-wlm and munge if missing, writes a slurm.conf with one partition
# ("local") holding this host, starts munged, slurmctld and slurmd, and waits until the node
# takes jobs. Idempotent: a Slurm that already answers is left as it is. Needs root.
set -euo pipefail

conf_dir=/etc/slurm
state=/var/spool/slurmctld
spool=/var/spool/slurmd
logs=/var/log/slurm

say() { echo "scripts/slurm-local.sh: $*" >&2; }

if sinfo -h -p local -o '%t' 2>/dev/null | grep -qE '^(idle|mix|alloc)'; then
    say "Slurm already runs (partition local)"
    exit 0
fi
if [ "$(id -u)" != 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
        exec sudo -n "$0" "$@"
    fi
    say "starting Slurm needs root (or sudo)"
    exit 1
fi
if ! command -v slurmctld >/dev/null 2>&1 || ! command -v slurmd >/dev/null 2>&1 || ! command -v munged >/dev/null 2>&1; then
    say "installing Debian's slurm-wlm and munge"
    DEBIAN_FRONTEND=noninteractive apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends slurm-wlm munge >/dev/null
fi

host=$(hostname -s)
mem_mb=$(awk '/MemTotal/ { printf "%d", $2 / 1024 * 0.9 }' /proc/meminfo)
# The node's layout as slurmd itself sees it (a CPUs= that disagrees drains the node).
layout=$(slurmd -C | head -n 1 | grep -oE '(CPUs|Boards|SocketsPerBoard|CoresPerSocket|ThreadsPerCore)=[0-9]+' | tr '\n' ' ')
cpus=$(echo "$layout" | grep -oE 'CPUs=[0-9]+' | cut -d= -f2)
mkdir -p "$conf_dir" "$state" "$spool" "$logs" /run/munge /var/log/munge /var/lib/munge
cat >"$conf_dir/slurm.conf" <<EOF
# Written by rodyn's scripts/slurm-local.sh: one node, one partition, for local benches.
ClusterName=rodyn-local
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$state
SlurmdSpoolDir=$spool
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=$logs/slurmctld.log
SlurmdLogFile=$logs/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
MaxArraySize=100001
MpiDefault=none
NodeName=$host ${layout}RealMemory=$mem_mb State=UNKNOWN
PartitionName=local Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
# No cgroup plugin is used (proctrack/linuxproc, task/none), so no cgroup.conf: containers
# often have no writable cgroup tree.
rm -f "$conf_dir/cgroup.conf"

if [ ! -s /etc/munge/munge.key ]; then
    dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
fi
chown -R munge:munge /etc/munge /run/munge /var/log/munge /var/lib/munge 2>/dev/null || true
chmod 0400 /etc/munge/munge.key
chmod 0755 /run/munge
if ! pgrep -x munged >/dev/null; then
    if id munge >/dev/null 2>&1; then
        runuser -u munge -- munged
    else
        munged --force
    fi
fi
start() {
    pgrep -x "$1" >/dev/null && return 0
    if ! "$1"; then
        say "$1 did not start; its log, $logs/$1.log:"
        tail -n 20 "$logs/$1.log" >&2 || true
        exit 1
    fi
}
start slurmctld
start slurmd

for _ in $(seq 1 60); do
    if sinfo -h -p local -o '%t' 2>/dev/null | grep -qE '^(idle|mix|alloc)'; then
        say "Slurm is up: partition local, node $host, $cpus CPUs"
        exit 0
    fi
    # A node that came back from an earlier start may wait in "down" or "drain".
    scontrol update NodeName="$host" State=RESUME >/dev/null 2>&1 || true
    sleep 1
done
say "Slurm did not come up; logs: $logs/slurmctld.log, $logs/slurmd.log"
sinfo >&2 || true
tail -n 20 "$logs/slurmctld.log" "$logs/slurmd.log" >&2 || true
exit 1
