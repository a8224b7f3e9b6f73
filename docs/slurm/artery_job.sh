#!/bin/bash
# A Slurm job for a scene too large for one machine: the FE on all allocated cores
# (dolfinx/PETSc, the cluster's MPI), then the agent stage in LAMMPS on all allocated cores
# (the LAMMPS wheel's own MPICH, launched by the project's rank-0 process).
#
#   sbatch --nodes=N docs/slurm/artery_job.sh SCENE OUT
#
# Set-up once on the cluster's login node, in the repository: `bash scripts/setup.sh` and
# `bash scripts/setup_lammps.sh` (or `make setup-lammps`). Adapt the #SBATCH lines and the
# `module load` line to your site. Untested on a cluster: on one 2-core machine the two steps
# below were run as written, with srun replaced by mpirun -n 2 (docs/lammps.md).
#SBATCH --job-name=artery
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=32
#SBATCH --cpus-per-task=1
#SBATCH --time=02:00:00
#SBATCH --output=%x_%j.out
set -euo pipefail
SCENE=${1:?usage: sbatch docs/slurm/artery_job.sh SCENE OUT}
OUT=${2:?usage: sbatch docs/slurm/artery_job.sh SCENE OUT}
cd "${SLURM_SUBMIT_DIR:-.}"
# module load openmpi   # the MPI that dolfinx was built with, if the site provides it
export OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}

# 1. FE only (output items without agent items): fe_history.h5 in $OUT/fe
srun -n "${SLURM_NTASKS}" .venv/bin/multiscale run "$SCENE" --out "$OUT/fe" --overwrite --no-progress \
    --set 'output.items=["summary", "fe_history"]'

# 2. Agents from that history. The project runs as one process (seeding, bonding, locating,
#    analysis); it starts `mpiexec -n K` of .venv-lammps for the agent stage, and that
#    mpiexec (MPICH's Hydra) places its K ranks on the job's nodes through Slurm.
export HYDRA_BOOTSTRAP=slurm
.venv/bin/multiscale run "$SCENE" --out "$OUT/agents" --overwrite --no-progress \
    --set "coupling.fe_history=\"$OUT/fe/fe_history.h5\"" --set 'agents.backend="lammps"' \
    --lammps-ranks "${SLURM_NTASKS}"
