#!/usr/bin/env bash
# impls/cuda/gpu_run.sh: one call on a GPU machine for the CUDA implementations (issue 5):
# install the carried wheels (jsonschema and its deps), build + install the project with
# pip (CMake builds emps_cuda, and emps_cpp), then run harness/gpu_check.py.
# Scheme checked: EMPS-SPEC.md sections 2 and 5. If the project's pip build fails (e.g. the
# C++ module), emps_cuda alone is built with CMake (EMPS_BUILD_CPP=OFF) so the GPU work
# still runs; the build log says which.
# usage: impls/cuda/gpu_run.sh [stages] [total_budget_s] [gpu_check options...]
set -o pipefail
OUT=${OUT:-/tmp/emps-gpu-out}
STAGES=${1:-device,agree,sanitize,det,bench,full3d,ncu}
BUDGET=${2:-420}
shift 2 2>/dev/null
START=$(date +%s)
mkdir -p "$OUT"
export CMAKE_BUILD_PARALLEL_LEVEL=$(nproc)
whl=$(ls .whl/*.whl 2>/dev/null | grep -v taichi)
if [ -n "$whl" ]; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site $whl || exit 3
  export PYTHONPATH=/tmp/site
fi
[ -f README.md ] || echo "# emps-bench" > README.md   # only on the device machine's copy, if missing
t0=$(date +%s)
if python3 -m pip install --no-build-isolation --no-deps -v . > "$OUT/build.log" 2>&1; then
  echo "pip install: ok in $(( $(date +%s) - t0 )) s"
else
  echo "pip install FAILED ($(( $(date +%s) - t0 )) s); building emps_cuda alone"; tail -30 "$OUT/build.log"
  cmake -S . -B /tmp/bcuda -DEMPS_BUILD_CPP=OFF -DCMAKE_BUILD_TYPE=Release \
    -Dpybind11_DIR=$(python3 -m pybind11 --cmakedir) >> "$OUT/build.log" 2>&1 &&
    cmake --build /tmp/bcuda -j >> "$OUT/build.log" 2>&1 || { tail -40 "$OUT/build.log"; exit 4; }
  export PYTHONPATH=/tmp/bcuda/impls/cuda/src:${PYTHONPATH}
fi
grep -E "emps_cuda:|emps_cpp|CMAKE_CUDA|error:" "$OUT/build.log" | head -12
python3 -c "import emps_cuda; print('emps_cuda', emps_cuda.__file__, emps_cuda.device_count())" || exit 5
LEFT=$(( BUDGET - ($(date +%s) - START) ))
echo "gpu_check budget: $LEFT s"
PYTHONUNBUFFERED=1 python3 -m harness.gpu_check --out "$OUT" --stages "$STAGES" --budget "$LEFT" "$@" 2>&1 | tee "$OUT/gpu_check.log"
