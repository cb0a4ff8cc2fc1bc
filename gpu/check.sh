#!/usr/bin/env bash
# The device check (issue 18): on a machine with an NVIDIA GPU, run the test suite on the real
# device and the CUDA benchmarks, and write one JSON of the results.
#
#   gpu/check.sh                 # results in out/gpu/ (check.json, suite.log, bench-*.log)
#   OUT=/path PY=python3 SUITE_S=300 BENCH_S=60 gpu/check.sh
#
# Needs numba, numba-cuda, h5py, mpi4py and pytest importable by $PY (a venv from
# `pip install -e ".[cuda,mpi,test]"`, or the image's Python). It never fails half-way: each
# part has its own time limit and its exit status and tail go into check.json.
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-out/gpu}
PY=${PY:-python3}
SUITE_S=${SUITE_S:-300}
BENCH_S=${BENCH_S:-90}
JOBS=${JOBS:-8}
mkdir -p "$OUT"
export NUMBA_ENABLE_CUDASIM=0
export PARTICLESIM_CACHE_DIR=${PARTICLESIM_CACHE_DIR:-$PWD/.cache/particlesim}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader > "$OUT/gpu.txt" 2>&1

# 1. the suite: every test body registered for the cuda backend runs on the device
XDIST=""
$PY -c "import xdist" 2>/dev/null && XDIST="-n $JOBS"
timeout "$SUITE_S" $PY -m pytest -q $XDIST -p no:cacheprovider tests -k "cuda" > "$OUT/suite.log" 2>&1
echo $? > "$OUT/suite.rc"

# 2. the benchmarks, --backend cuda (float32), one JSON line each
bench() {  # name, then the arguments of `particlesim bench`
    local name=$1; shift
    timeout "$BENCH_S" $PY -m particlesim bench "$@" --backend cuda --json > "$OUT/bench-$name.log" 2>&1
    echo $? > "$OUT/bench-$name.rc"
}
bench dem_1m dem --n 1048576 --steps 200
bench dem_64k dem --n 65536 --steps 200
bench boids_1m boids --n 1048576 --steps 50
bench fountain fountain --steps 200
bench nbody_64k nbody --n 65536
bench sph_64k sph --n 65536 --steps 50
bench pbf_64k pbf --n 65536 --steps 50
bench cellular_100k cellular --n 100000 --steps 50

# 3. one JSON of everything
$PY - "$OUT" <<'PYEOF'
import glob, json, os, sys
out = sys.argv[1]
def tail(p, n=4000):
    try:
        return open(p, errors="replace").read()[-n:]
    except OSError:
        return None
def rc(p):
    try:
        return int(open(p).read().strip())
    except (OSError, ValueError):
        return None
res = {"gpu": tail(os.path.join(out, "gpu.txt"), 500),
       "suite": {"rc": rc(os.path.join(out, "suite.rc")), "tail": tail(os.path.join(out, "suite.log"), 3000)},
       "bench": {}}
for log in sorted(glob.glob(os.path.join(out, "bench-*.log"))):
    name = os.path.basename(log)[6:-4]
    text = open(log, errors="replace").read()
    rec = None
    for line in reversed(text.splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                rec = json.loads(line)
                break
            except ValueError:
                pass
    res["bench"][name] = {"rc": rc(log[:-4] + ".rc"), "result": rec, "tail": None if rec else text[-1500:]}
with open(os.path.join(out, "check.json"), "w") as f:
    json.dump(res, f, indent=1)
print(json.dumps({"suite_rc": res["suite"]["rc"],
                  "bench": {k: (v["rc"], bool(v["result"])) for k, v in res["bench"].items()}}))
PYEOF
