#!/usr/bin/env bash
# Debian packages the tests use: LIGGGHTS (engine comparison), Slurm + munge (HPC tests), and a C
# compiler for slswf's native step kernels (built at first use; without one slswf runs them in numpy).
set -euo pipefail
need=()
command -v liggghts >/dev/null || need+=(liggghts)
command -v slurmctld >/dev/null || need+=(slurmctld)
command -v slurmd >/dev/null || need+=(slurmd)
command -v sbatch >/dev/null || need+=(slurm-client)
command -v munged >/dev/null || need+=(munge)
command -v cc >/dev/null || need+=(gcc)
if [ ${#need[@]} -gt 0 ]; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
fi
echo "system deps: liggghts $(command -v liggghts), sbatch $(command -v sbatch)"
