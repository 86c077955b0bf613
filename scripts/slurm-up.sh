#!/usr/bin/env bash
# Start a real single-node Slurm on this machine for the HPC tests (root, no systemd, no cgroups;
# docs/architecture.md, "HPC"). Idempotent; `scripts/slurm-down.sh` stops it.
set -euo pipefail
DIR=${SLSWF_SLURM_DIR:-/var/tmp/slswf-slurm}
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v munged >/dev/null; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends slurmctld slurmd slurm-client munge >/dev/null
fi
if [ ! -s /etc/munge/munge.key ]; then
  dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key 2>/dev/null
  chown munge:munge /etc/munge/munge.key && chmod 400 /etc/munge/munge.key
fi
mkdir -p /run/munge && chown munge:munge /run/munge && chmod 755 /run/munge
pgrep -x munged >/dev/null || runuser -u munge -- /usr/sbin/munged
# slurmctld and slurmd authenticate through munge: wait until a credential round-trips.
for _ in $(seq 1 20); do munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && break; sleep 0.5; done
host=$(hostname -s)
getent hosts "$host" >/dev/null || echo "127.0.0.1 $host" >> /etc/hosts
mkdir -p "$DIR/state" "$DIR/spool" "$DIR/log" /etc/slurm
# The hardware line without RealMemory, and config_overrides below: a node whose hardware reads
# lower at registration than in its configuration is otherwise refused (state INVAL, "Low
# RealMemory"), and the tests ask for no memory.
node=$(slurmd -C | sed -n '1{s/ RealMemory=[0-9]*//;p}')
cat > /etc/slurm/slurm.conf <<CONF
ClusterName=slswf
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/filetxt
JobCompLoc=$DIR/log/jobcomp.txt
MpiDefault=none
ReturnToService=2
SlurmdParameters=config_overrides
MinJobAge=3600
SchedulerParameters=batch_sched_delay=0,sched_min_interval=0,kill_invalid_depend
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/slurmctld.pid
SlurmdPidFile=$DIR/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
$node NodeAddr=127.0.0.1 State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF

# a live daemon, not a zombie its parent has not reaped yet (pgrep counts those)
running() { pgrep -r R,S,D -x "$1" >/dev/null; }
# `|| true`: while slurmctld is still starting, sinfo fails, and under pipefail that would end the script.
node_state() { sinfo -h -N -o "%T" 2>/dev/null | head -1 || true; }
report() {
  echo "slurm did not come up; see $DIR/log" >&2
  echo "--- sinfo -R; scontrol show node" >&2
  sinfo -R >&2 2>&1 || true
  scontrol show node >&2 2>&1 || true
  echo "--- munge: $(munge -n 2>&1 | unmunge 2>&1 | head -1)" >&2
  echo "--- processes: $(pgrep -a -f 'slurmctld|slurmd|munged' | tr '\n' ';')" >&2
  for f in slurmctld slurmd; do echo "--- $DIR/log/$f.log (tail)" >&2; tail -n 25 "$DIR/log/$f.log" >&2 2>/dev/null || true; done
}
# Up to three starts of about 30 s each: a daemon that died is started again, and a node that
# came up DOWN, DRAINED or INVAL (not responding yet, or a first registration refused) is resumed.
for attempt in 1 2 3; do
  running slurmctld || slurmctld || echo "slurmctld exited with $?" >&2
  running slurmd || slurmd || echo "slurmd exited with $?" >&2
  for i in $(seq 1 60); do
    state=$(node_state)
    if echo "$state" | grep -qxE "idle|mixed|allocated"; then  # not idle* (not responding)
      echo "slurm up: $(sinfo -h -o '%P %D %T %c')"
      exit 0
    fi
    if [ $((i % 10)) -eq 0 ] && echo "$state" | grep -qiE "down|drain|fail|inval"; then
      scontrol update nodename="$host" state=resume 2>/dev/null || true
    fi
    sleep 0.5
  done
  echo "slurm not up after start $attempt (node state: ${state:-none})" >&2
  [ "$attempt" -eq 3 ] && break
  echo "starting it again" >&2
  bash "$(dirname "$0")/slurm-down.sh"
  sleep 1
done
report
exit 1
