#!/usr/bin/env bash
# Starts a one-node Slurm cluster on this machine (munged, slurmctld, slurmd), for the
# Slurm executor's tests and for trying `hwcpipe run --executor slurm` without a cluster.
# Needs root (slurmd starts jobs as their user) and Debian's slurmctld, slurmd,
# slurm-client and munge packages. Idempotent: a running cluster is left as it is.
#   scripts/slurm-one-node.sh          start (prints `sinfo` when the node is up)
#   scripts/slurm-one-node.sh stop     stop the daemons
set -euo pipefail

conf_dir=/etc/slurm
run_dir=/var/run/hwcpipe-slurm
log_dir=/var/log/slurm
spool=/var/spool/slurm

if [ "${1:-start}" = "stop" ]; then
  pkill -x slurmd || true
  pkill -x slurmctld || true
  pkill -x munged || true
  for _ in $(seq 1 50); do
    pgrep -x slurmd >/dev/null || pgrep -x slurmctld >/dev/null || pgrep -x munged >/dev/null || exit 0
    sleep 0.2
  done
  echo "slurm-one-node.sh: the daemons did not stop" >&2
  exit 1
fi

if [ "$(id -u)" -ne 0 ]; then
  echo "slurm-one-node.sh: needs root (slurmd runs jobs as their user)" >&2
  exit 1
fi
for cmd in munged slurmctld slurmd sbatch sinfo; do
  command -v "$cmd" >/dev/null || {
    echo "slurm-one-node.sh: $cmd not found (apt-get install slurmctld slurmd slurm-client munge)" >&2
    exit 1
  }
done

mkdir -p "$run_dir" "$log_dir" "$spool/ctld" "$spool/d" "$conf_dir"

# munge: the key the package made (or a fresh one), the daemon as its own user.
if ! pgrep -x munged >/dev/null; then
  [ -s /etc/munge/munge.key ] || mungekey --create --keyfile /etc/munge/munge.key
  chown munge:munge /etc/munge/munge.key && chmod 400 /etc/munge/munge.key
  mkdir -p /run/munge /var/log/munge /var/lib/munge
  chown munge:munge /run/munge /var/log/munge /var/lib/munge
  runuser -u munge -- /usr/sbin/munged
fi

# slurm.conf: this host as the one node, with what `slurmd -C` finds (memory a little
# under, so the node is not drained for having less than it claims).
node=$(slurmd -C | head -1 | sed -E 's/ RealMemory=([0-9]+)/ RealMemory=\1/')
mem=$(echo "$node" | sed -E 's/.*RealMemory=([0-9]+).*/\1/')
node=$(echo "$node" | sed -E "s/RealMemory=[0-9]+/RealMemory=$((mem * 9 / 10))/")
name=$(echo "$node" | sed -E 's/^NodeName=([^ ]+).*/\1/')
cat > "$conf_dir/slurm.conf" <<CONF
ClusterName=hwcpipe
SlurmctldHost=$name
SlurmUser=root
AuthType=auth/munge
StateSaveLocation=$spool/ctld
SlurmdSpoolDir=$spool/d
SlurmctldPidFile=$run_dir/slurmctld.pid
SlurmdPidFile=$run_dir/slurmd.pid
SlurmctldLogFile=$log_dir/slurmctld.log
SlurmdLogFile=$log_dir/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
ReturnToService=2
# No slurmdbd here: sacct reads the job completion log (sacct --completion).
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/filetxt
JobCompLoc=$log_dir/jobcomp.log
MinJobAge=600
KillWait=30
SchedulerParameters=sched_interval=2
$node State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
CONF

fail() {
  echo "slurm-one-node.sh: $1 did not start; its log:" >&2
  tail -20 "$log_dir/$1.log" >&2 || true
  exit 1
}
pgrep -x slurmctld >/dev/null || slurmctld || fail slurmctld
pgrep -x slurmd >/dev/null || slurmd || fail slurmd

for _ in $(seq 1 60); do
  if sinfo -h -o '%T' 2>/dev/null | grep -q -E '^(idle|mixed|allocated)'; then
    sinfo
    exit 0
  fi
  sleep 1
done
echo "slurm-one-node.sh: the node did not come up; see $log_dir/slurmctld.log and slurmd.log" >&2
sinfo >&2 || true
tail -20 "$log_dir/slurmctld.log" "$log_dir/slurmd.log" >&2 || true
exit 1
