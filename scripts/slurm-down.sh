#!/usr/bin/env bash
# Stop the single-node Slurm started by scripts/slurm-up.sh.
DIR=${SLSWF_SLURM_DIR:-/var/tmp/slswf-slurm}
for pid in "$DIR/slurmd.pid" "$DIR/slurmctld.pid"; do
  [ -f "$pid" ] && kill "$(cat "$pid")" 2>/dev/null
done
pkill -x slurmd 2>/dev/null; pkill -x slurmctld 2>/dev/null
exit 0
