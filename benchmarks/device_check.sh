#!/usr/bin/env bash
# The GPU figures of issues 4 and 6 in one call of the device tool (a few minutes on an H100):
# the network's ms per step and intervals/s at 346x260 and 240x180 (one stream with the per-stage
# profile and the faithful path; 16 streams batched, fast path only), then training steps/s.
#
# The device machine's python3 already holds torch, torchvision, numba, lightning, h5py, OpenCV,
# scikit-image and tqdm; nothing is installed there, fedetr runs from src/. The released checkpoint
# does not travel from ../shared: copy it first into the ignored folder .device/ (never commit it),
#     mkdir -p .device && cp ../shared/weights/fedetr_official.ckpt .device/
# then: device run, carry [".device"], command "bash benchmarks/device_check.sh", timeout_s 540.
# Every log also lands in $OUT (the device tool brings it back). A dry run on the CPU first:
#     FEDETR_DEVICE=cpu FEDETR_SIZES=60x80 FEDETR_REPS=2 FEDETR_STEPS=2 FEDETR_CONFIG=cpu bash benchmarks/device_check.sh
set -uo pipefail
export PYTHONPATH="$PWD/src" PYTHONUNBUFFERED=1
out="${OUT:-/tmp/fedetr-device}"
mkdir -p "$out"
ckpt=.device/fedetr_official.ckpt
device="${FEDETR_DEVICE:-cuda}" reps="${FEDETR_REPS:-20}" steps="${FEDETR_STEPS:-20}" config="${FEDETR_CONFIG:-default}"
read -r -a sizes <<< "${FEDETR_SIZES:-260x346 180x240}"
accelerator=$([ "$device" = cpu ] && echo cpu || echo gpu)
[ -f "$ckpt" ] || { echo "no $ckpt: copy the released checkpoint there first (see the header)"; exit 2; }
run() {  # name, command...: one step's log to $out/name.txt, 150 s at most
    local name=$1; shift
    echo "== $name: $*"
    timeout 150 "$@" 2>&1 | tee "$out/$name.txt"
}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>&1 | tee "$out/gpu.txt"
python=$(command -v python3)
[ -x .venv/bin/python ] && [ "$device" = cpu ] && python=.venv/bin/python  # a dry run here
run network_b1 "$python" benchmarks/bench_network.py --device "$device" --checkpoint "$ckpt" --reps "$reps" \
    --threads 16 --sizes "${sizes[@]}"
run network_b16 "$python" benchmarks/bench_network.py --device "$device" --checkpoint "$ckpt" --reps "$reps" \
    --threads 16 --sizes "${sizes[@]}" --batch 16 --no-profile --no-faithful
run train "$python" benchmarks/bench_train.py --accelerator "$accelerator" --config "$config" --steps "$steps" --threads 16
