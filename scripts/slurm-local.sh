#!/usr/bin/env bash
# A single-node Slurm cluster on this machine, to run pgrl's cluster recipe for real
# (docs/cluster.md): Debian's slurm-wlm and munge, slurmctld + slurmd on localhost,
# one node with all of this machine's CPUs in a default partition. Needs root.
#
#   scripts/slurm-local.sh up      install (first time), configure and start; waits for the node
#   scripts/slurm-local.sh down    stop the daemons (the packages stay installed)
#   scripts/slurm-local.sh status  sinfo and the queue
set -euo pipefail
HOST=$(hostname -s)
CPUS=$(nproc)
STATE=/var/spool/slurm-local
CONF=/etc/slurm/slurm.conf

up() {
  if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq slurm-wlm munge >/dev/null
  fi
  mkdir -p /etc/slurm "$STATE/ctld" "$STATE/d" /var/log/slurm-local /run/munge /var/lib/munge /var/log/munge
  if [ ! -s /etc/munge/munge.key ]; then
    mkdir -p /etc/munge
    dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key status=none
  fi
  chown -R munge:munge /etc/munge /run/munge /var/lib/munge /var/log/munge 2>/dev/null || true
  chmod 0400 /etc/munge/munge.key
  pgrep -x munged >/dev/null || munged --force
  cat > "$CONF" <<CONF
ClusterName=pgrl-local
SlurmctldHost=$HOST(127.0.0.1)
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SlurmUser=root
SlurmdUser=root
ReturnToService=2
StateSaveLocation=$STATE/ctld
SlurmdSpoolDir=$STATE/d
SlurmctldPidFile=$STATE/slurmctld.pid
SlurmdPidFile=$STATE/slurmd.pid
SlurmctldLogFile=/var/log/slurm-local/slurmctld.log
SlurmdLogFile=/var/log/slurm-local/slurmd.log
JobRequeue=1
MpiDefault=none
SchedulerType=sched/backfill
NodeName=$HOST NodeAddr=127.0.0.1 CPUs=$CPUS State=UNKNOWN
PartitionName=main Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
CONF
  rm -f /etc/slurm/cgroup.conf  # 22.05 has no 'disabled'; linuxproc + task/none need none
  pgrep -x slurmctld >/dev/null || slurmctld
  pgrep -x slurmd >/dev/null || slurmd
  for _ in $(seq 60); do
    if sinfo -h -o '%T' 2>/dev/null | grep -qx idle; then sinfo; return 0; fi
    sleep 1
  done
  echo "slurm-local: the node did not come up idle; see /var/log/slurm-local/" >&2
  sinfo >&2 || true
  return 1
}

down() {
  pkill -x slurmd || true
  pkill -x slurmctld || true
  pkill -x munged || true
  echo "slurm-local: stopped"
}

case "${1:-}" in
  up) up ;;
  down) down ;;
  status) sinfo; squeue ;;
  *) echo "usage: $0 up|down|status" >&2; exit 2 ;;
esac
