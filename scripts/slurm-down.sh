#!/usr/bin/env bash
# Stop the single-node Slurm started by scripts/slurm-up.sh, and wait until it is gone: a
# slurmctld that is still shutting down would be taken for a running one by the next slurm-up.
DIR=${SLSWF_SLURM_DIR:-/var/tmp/slswf-slurm}
for pid in "$DIR/slurmd.pid" "$DIR/slurmctld.pid"; do
  [ -f "$pid" ] && kill "$(cat "$pid")" 2>/dev/null
done
pkill -x slurmd 2>/dev/null; pkill -x slurmctld 2>/dev/null
for _ in $(seq 1 40); do
  # live ones only: a zombie (exited, its parent not yet reaping it) is gone for the next slurm-up
  pgrep -r R,S,D -x slurmd >/dev/null || pgrep -r R,S,D -x slurmctld >/dev/null || exit 0
  sleep 0.25
done
pkill -KILL -x slurmd 2>/dev/null; pkill -KILL -x slurmctld 2>/dev/null
exit 0
