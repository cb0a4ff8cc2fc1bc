#!/usr/bin/env bash
# The scaling model's measurements on this machine: P = 1..4, DEM cube and SPH block, strong scaling,
# one JSON record per point appended to $OUT (default docs/data/mpi_measure.jsonl), then the model:
#   mpi_runs/measure_local.sh                 # P = 1 2 3 4
#   RANKS="1 2" DEM_N=1048576 mpi_runs/measure_local.sh
# One numba thread per rank (P ranks use P cores; P > cores oversubscribes: those step times measure
# the machine, not the code; the traffic counts are exact at any P).
set -euo pipefail
HERE="$(cd "$(dirname "$0")/.." && pwd)"
PY=${PYTHON:-$(command -v python3)}
MPIRUN=${MPIRUN:-$(dirname "$PY")/mpirun}
[ -x "$MPIRUN" ] || MPIRUN=$(command -v mpirun)
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_mpi_yield_when_idle=1
export NUMBA_NUM_THREADS=1 PYTHONPATH="$HERE${PYTHONPATH:+:$PYTHONPATH}"
OUT=${OUT:-$HERE/docs/data/mpi_measure.jsonl}
RANKS=${RANKS:-1 2 3 4}
DEM_N=${DEM_N:-131072}
SPH_N=${SPH_N:-32768}
STEPS=${STEPS:-5}
FRAMES=${FRAMES:-3}
mkdir -p "$(dirname "$OUT")"
for P in $RANKS; do
  for CASE in dem sph; do
    N=$DEM_N; [ "$CASE" = sph ] && N=$SPH_N
    echo "== P=$P $CASE N=$N $(uptime)" >&2
    "$MPIRUN" --oversubscribe -n "$P" "$PY" "$HERE/mpi_runs/measure.py" --case "$CASE" --n "$N" \
        --steps "$STEPS" --frames "$FRAMES" --repeats 2 | grep '^{' >> "$OUT"
  done
done
"$PY" "$HERE/mpi_runs/model.py" "$OUT"
