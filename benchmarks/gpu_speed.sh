#!/usr/bin/env bash
# The speed measurements of docs/benchmarks.md, in device calls of under ten minutes each, on one
# warm GPU machine (the package set of ../shared/device/README.md installed under /tmp/site).
#
#   bash benchmarks/gpu_speed.sh fresh OUT   # first on a fresh machine: time to the first iteration,
#                                            # then env steps/s per MuJoCo Warp graph mode and batch
#   bash benchmarks/gpu_speed.sh train OUT [GRAPH_MODE]
#                                            # training at the paper's shape per graph mode, profiles
#                                            # of one iteration, compile with XLA's autotuning off,
#                                            # DoorOpen at 32,768-65,536 worlds, impl="jax" rows
#
# SRC (default: this checkout) is the source tree on PYTHONPATH. Each step has its own time limit,
# so one that hangs leaves the others their time; every step writes its JSON as it goes.
set -u
part=${1:?fresh or train}
out=${2:?output folder}
mode=${3:-auto}
src=${SRC:-$(pwd)}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
quiet() { grep -v "^Module \|^Warp \|^   \|^     " "$@"; }
case "$part" in
  fresh)
    nvidia-smi --query-gpu=name,driver_version --format=csv,noheader > "$out/gpu.txt"
    timeout 250 python "$src/benchmarks/first_iteration.py" --skip-no-prebuild --out "$out/first_iteration.json" \
      > "$out/first_iteration.log" 2>&1
    export WARP_CACHE_PATH=${WARP_CACHE_PATH:-/tmp/warpcache}
    timeout 280 python "$src/benchmarks/env_throughput.py" --tasks DoorReach --impls warp \
      --graph-modes auto jax warp_staged none --batch-sizes 128 1024 8192 32768 \
      --out "$out/env_graph_modes.json" > "$out/env_graph_modes.log" 2>&1
    cat "$out/gpu.txt" "$out/first_iteration.md"; quiet "$out/env_graph_modes.log" | tail -20
    ;;
  train)
    export WARP_CACHE_PATH=${WARP_CACHE_PATH:-/tmp/warpcache}
    timeout 200 python "$src/benchmarks/train_graph_modes.py" --algo trpo --num-envs 16 --seeds 8 \
      --graph-modes auto "$mode" --out "$out/train_graph_trpo_16x8.json" > "$out/train.log" 2>&1
    timeout 80 python "$src/benchmarks/profile_iteration.py" --algo trpo --num-envs 16 --seeds 8 --graph-mode "$mode" \
      --out "$out/profile_trpo_16x8.json" >> "$out/train.log" 2>&1
    timeout 80 python "$src/benchmarks/profile_iteration.py" --algo ppo --num-envs 4096 --set num_minibatches=32 \
      --graph-mode "$mode" --out "$out/profile_ppo_4096.json" >> "$out/train.log" 2>&1
    XLA_FLAGS="--xla_gpu_autotune_level=0" timeout 70 python "$src/benchmarks/profile_iteration.py" --algo ppo \
      --num-envs 4096 --set num_minibatches=32 --graph-mode "$mode" --out "$out/profile_ppo_4096_autotune0.json" \
      >> "$out/train.log" 2>&1
    timeout 120 python "$src/benchmarks/env_throughput.py" --tasks DoorOpen --impls warp --graph-modes auto "$mode" \
      --batch-sizes 32768 65536 --out "$out/env_door_open.json" >> "$out/train.log" 2>&1
    quiet "$out/train.log" | grep -v "^{" | tail -60
    ;;
  *) echo "unknown part $part (fresh or train)"; exit 2 ;;
esac
ls -la "$out"
