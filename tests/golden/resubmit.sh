#!/bin/bash
#SBATCH --job-name=slswf-pa12-table1
#SBATCH --array=0,1,3
#SBATCH --output=logs/%A_%a.out
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=1
#SBATCH --time=01:00:00
#SBATCH --signal=B:USR1@120
#
# slswf batch: array task N runs the case folder listed at index N in manifest.json; each
# case folder holds its resolved scene, deck and bed. Submit by hand from this folder with
# `sbatch submit.sh`. Slurm sends SIGUSR1 120 s before the time limit: the case then
# writes a checkpoint and stops, and `slswf resubmit` continues it from there.
set -euo pipefail
cd <BATCH>
exec <PYTHON> -m slswf.hpc.task --batch <BATCH> --index "$SLURM_ARRAY_TASK_ID"
