#!/bin/bash
# The curves of docs/mpi.md's scaling model, measured on a cluster: sbatch mpi_runs/scaling_model.sbatch
# Strong scaling (fixed N) and weak scaling (fixed N per rank) of the DEM cube and the SPH block, at
# P = 1, 2, 4, ... up to the job's task count, each point one `srun -n P python mpi_runs/measure.py`
# (step time, halo bytes, the frame time of the gathered and the per-rank layouts). The records
# go to $OUT (JSON lines); `python mpi_runs/model.py $OUT --nic-gbs ... --fs-gbs ...` refits the model
# with this machine's numbers. Edit the resources; keep --cpus-per-task = NUMBA_NUM_THREADS.
#SBATCH --job-name=particlesim-scaling
#SBATCH --nodes=16
#SBATCH --ntasks-per-node=64
#SBATCH --cpus-per-task=1
#SBATCH --time=04:00:00
#SBATCH --output=particlesim-scaling-%j.out
set -euo pipefail
export NUMBA_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}
export OMPI_MCA_mpi_yield_when_idle=1
# compile once (the kernel cache is shared by every rank and every point: put it on a shared file system)
export PARTICLESIM_CACHE_DIR=${PARTICLESIM_CACHE_DIR:-$SLURM_SUBMIT_DIR/.cache/particlesim}
OUT=${OUT:-$SLURM_SUBMIT_DIR/mpi_measure-${SLURM_JOB_ID}.jsonl}
IO_DIR=${IO_DIR:-$SLURM_SUBMIT_DIR/scratch-${SLURM_JOB_ID}}   # frames go here: a parallel file system
DEM_STRONG=${DEM_STRONG:-134217728}    # 2^27 particles (slabs stop at 512 cells along the axis)
DEM_WEAK=${DEM_WEAK:-1048576}          # 2^20 per rank
SPH_STRONG=${SPH_STRONG:-33554432}     # 2^25
SPH_WEAK=${SPH_WEAK:-262144}           # 2^18 per rank
STEPS=${STEPS:-10}
FRAMES=${FRAMES:-3}
mkdir -p "$IO_DIR"
P=1
while [ "$P" -le "$SLURM_NTASKS" ]; do
  for spec in "dem $DEM_STRONG 0" "dem $DEM_WEAK 1" "sph $SPH_STRONG 0" "sph $SPH_WEAK 1"; do
    set -- $spec
    N=$2; [ "$3" = 1 ] && N=$(( $2 * P ))
    srun -n "$P" --cpu-bind=cores python mpi_runs/measure.py --case "$1" --n "$N" --steps "$STEPS" \
        --frames "$FRAMES" --dir "$IO_DIR" | grep '^{' | sed "s/^{/{\"series\": \"$([ "$3" = 1 ] && echo weak || echo strong)\", /" >> "$OUT"
  done
  P=$(( P * 2 ))
done
python mpi_runs/model.py "$OUT"
