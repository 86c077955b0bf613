"""HPC batch execution: self-contained batch folders, Slurm job arrays, MPI ranks."""
