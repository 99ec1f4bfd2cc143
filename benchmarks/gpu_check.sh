#!/usr/bin/env bash
# The GPU path in one go, for a machine with a CUDA GPU and its own torch (GPU time is scarce, so
# everything that needs one is here, in one call of about 6 minutes):
#   1. the GPU's name and torch's view of it             -> OUT/gpu.json
#   2. the tests that need a GPU (sync-free updates of every algorithm, exact resume, a CPU policy
#      exported from a GPU run; the GPU benchmark smoke run)   -> OUT/gpu_tests.log
#   3. bench_training on the GPU: fdq (eager, as CUDA graphs, bf16) vs d3rlpy, same data and config,
#      rounds interleaved                                -> OUT/training_cuda.json
#   4. bench_seed_batching on the GPU: K seeds as one batched model -> OUT/seed_batching_cuda.json
#
#   benchmarks/gpu_check.sh OUT_DIR
#
# It runs with the machine's `python3` (or FDQ_PYTHON; it must hold torch with CUDA, numpy, h5py, PyYAML, tqdm and
# pytest); fdq is used from this checkout. d3rlpy comes from FDQ_D3RLPY_PYTHON (a python that has it),
# or from FDQ_WHEELS, a folder of wheels (d3rlpy 2.8.1 and what it needs beyond the above) installed
# into a temporary folder, for a machine without internet; without either, only the fdq side runs.
# Without a CUDA GPU it says so and exits 0. FDQ_GPU_CHECK_DEVICE=cpu runs the same steps on the CPU
# at smoke size, to check the script itself where there is no GPU.
set -euo pipefail
out="${1:?usage: gpu_check.sh OUT_DIR}"
cd "$(dirname "$0")/.."
mkdir -p "$out"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1 MPLBACKEND=Agg
python="${FDQ_PYTHON:-python3}"
device="${FDQ_GPU_CHECK_DEVICE:-cuda}"
if [ "$device" = cuda ] && ! "$python" -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)'; then
    echo "gpu_check: no CUDA GPU visible to $python's torch: nothing to check here"
    exit 0
fi

if [ -z "${FDQ_D3RLPY_PYTHON:-}" ] && [ -n "${FDQ_WHEELS:-}" ]; then
    site="$(mktemp -d)"
    "$python" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target "$site" "$FDQ_WHEELS"/*.whl
    # The d3rlpy worker is this python with the wheels on its path (bench_training starts it as a child).
    wrapper="$site/python-d3rlpy"
    printf '#!/bin/sh\nPYTHONPATH="%s${PYTHONPATH:+:$PYTHONPATH}" exec %s "$@"\n' "$site" "$(command -v "$python")" > "$wrapper"
    chmod +x "$wrapper"
    export FDQ_D3RLPY_PYTHON="$wrapper"
fi
d3rlpy=(--no-d3rlpy)
if [ -n "${FDQ_D3RLPY_PYTHON:-}" ] && "$FDQ_D3RLPY_PYTHON" -c 'import d3rlpy' 2>/dev/null; then
    d3rlpy=(--d3rlpy-python "$FDQ_D3RLPY_PYTHON")
else
    echo "gpu_check: no d3rlpy (FDQ_D3RLPY_PYTHON / FDQ_WHEELS): the fdq side only" >&2
fi

"$python" - "$out/gpu.json" "$device" <<'EOF'
import json, platform, sys
import torch
path, device = sys.argv[1], sys.argv[2]
info = {"device": device, "torch": torch.__version__, "cuda": torch.version.cuda, "python": platform.python_version()}
if device == "cuda":
    p = torch.cuda.get_device_properties(0)
    info.update(gpu=torch.cuda.get_device_name(0), memory_gib=round(p.total_memory / 2**30, 1),
                multiprocessors=p.multi_processor_count, capability=list(torch.cuda.get_device_capability(0)),
                bf16=torch.cuda.is_bf16_supported())
json.dump(info, open(path, "w"), indent=2)
print(json.dumps(info))
EOF

if [ "$device" = cuda ]; then
    quick=(--rounds 3 --seconds 2)
    seeds=(--seeds 1,4,16)
else
    quick=(--quick)
    seeds=(--quick)
fi
status=0
"$python" -m pytest -q -p no:cacheprovider test/core/test_device.py test/project/test_benchmarks.py -k "gpu or cuda or device" \
    2>&1 | tee "$out/gpu_tests.log" || status=$?
# On a GPU fdq runs eagerly, as CUDA graphs (fdq_graphs) and in bf16; should the capture fail there,
# the eager figures are measured again without it, so that one failure does not cost them too.
if ! "$python" -m benchmarks.bench_training --device "$device" "${quick[@]}" "${d3rlpy[@]}" \
    --out "$out/training_$device.json"; then
    status=1
    if [ "$device" = cuda ]; then
        echo "gpu_check: bench_training failed; again without captured graphs" >&2
        "$python" -m benchmarks.bench_training --device "$device" --variants fdq,fdq_bf16 "${quick[@]}" \
            "${d3rlpy[@]}" --out "$out/training_${device}_eager.json" || true
    fi
fi
"$python" -m benchmarks.bench_seed_batching --device "$device" "${seeds[@]}" "${d3rlpy[@]}" \
    --out "$out/seed_batching_$device.json" || status=$?
echo "gpu_check: done (exit $status); results in $out"
exit "$status"
