#!/usr/bin/env bash
# Run the numerical tests once per OpenBLAS kernel, on one thread: a result that depends on the
# kernel (the floating-point path) fails here, not on the next machine. The kernels: SkylakeX
# where the CPU has AVX-512, then Haswell, Sandybridge and Prescott (every x86-64 runs those).
#   bash tests/kernels.sh [PYTEST ARGS...]     (from the project root, after `make fmus`)
# The HIL tests run over a pseudo-terminal in real time and do no linear algebra worth a
# kernel, so they are left to `make test`.
set -uo pipefail
cd "$(dirname "$0")/.."
kernels=(Haswell Sandybridge Prescott)
grep -q avx512f /proc/cpuinfo 2>/dev/null && kernels=(SkylakeX "${kernels[@]}")
files=$(ls tests/test_*.py | grep -v -e test_hil_ -e test_libcosim)
status=0
for k in "${kernels[@]}"; do
  echo "== OPENBLAS_CORETYPE=$k OPENBLAS_NUM_THREADS=1"
  OPENBLAS_CORETYPE=$k OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 \
    .venv/bin/python -m pytest -q -p no:cacheprovider $files "$@" | tail -n 3 || status=1
done
exit $status
