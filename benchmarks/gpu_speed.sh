#!/usr/bin/env bash
# The speed measurements of docs/benchmarks.md, in device calls of under ten minutes each, on one
# warm GPU machine (the package set of ../shared/device/README.md installed under /tmp/site).
#
#   bash benchmarks/gpu_speed.sh fresh OUT   # first on a fresh machine: time to the first iteration,
#                                            # then env steps/s per MuJoCo Warp graph mode and batch
#   bash benchmarks/gpu_speed.sh train OUT [GRAPH_MODE]
#                                            # the other graph modes at small batches, profiles of one
#                                            # iteration (TRPO at the paper's shape, PPO at 4,096),
#                                            # training at the paper's shape, DoorOpen at 32,768-65,536
#                                            # worlds, the PPO compile with XLA's autotuning off
#   bash benchmarks/gpu_speed.sh carried OUT CACHE.tgz
#                                            # first on a fresh machine: time to the first iteration
#                                            # with a Warp kernel cache built elsewhere for this GPU
#                                            # (benchmarks/warp_cache_aot.py, tarred), then reruns
#   bash benchmarks/gpu_speed.sh targets OUT [JAX_CACHE.tgz]
#                                            # time to 95 % (PPO, improved PPO; JAX cache empty, or
#                                            # PPO's carried from an earlier machine, then warm), with
#                                            # XLA's options as the `compile` part chose them on this
#                                            # machine (~5 minutes); PPO's JAX cache comes back split
#   bash benchmarks/gpu_speed.sh throughput OUT [TRAIN_WORLDS,...]
#                                            # DoorOpen env-only at 32,768-131,072 worlds, training vs
#                                            # rollout-only vs Brax at 4,096 and 32,768 worlds
#                                            # (~8 minutes)
#   bash benchmarks/gpu_speed.sh compile OUT # XLA's compile options against compile time and speed
#                                            # (PPO, improved PPO, TRPO; ~7 minutes)
#   bash benchmarks/gpu_speed.sh start OUT   # a first run's start-up with the chunk compiled in the
#                                            # background, and without (~4 minutes)
#   bash benchmarks/gpu_speed.sh jax OUT [TASK:WORLDS,...]
#                                            # env-only impl="jax" rows (default: DoorOpen at
#                                            # 32,768 worlds; ~3 minutes a row)
#   bash benchmarks/gpu_speed.sh copies OUT  # first: the one-call substeps' physics test on the GPU;
#                                            # then the paper's shape (TRPO, 8 seeds x 16 worlds)
#                                            # profiled with the substeps in one call and one call
#                                            # each, without XLA's command buffers, with Warp's staged
#                                            # graph, with 16-step unrolls; PPO at 4,096 both ways
#
# SRC (default: this checkout) is the source tree on PYTHONPATH. Each step has its own time limit,
# so one that hangs leaves the others their time; every step writes its JSON as it goes.
set -u
part=${1:?fresh, carried, train, targets, throughput, compile, start, jax or copies}
out=${2:?output folder}
mode=${3:-auto}
src=${SRC:-$(pwd)}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
quiet() { grep -v "^Module \|^Warp \|^   \|^     " "$@"; }
# The measuring parts' set-up: results gather outside OUT and `pack` puts them into OUT/raw.tgz
# after every step, so a call cut short at its limit still brings back what finished (a call
# returns at most eight files); the log is OUT/NAME.log; the card is recorded with them.
staged() {
  export WARP_CACHE_PATH=${WARP_CACHE_PATH:-/tmp/warpcache}
  raw=$(mktemp -d); log="$out/$1.log"
  nvidia-smi --query-gpu=name,driver_version --format=csv,noheader > "$raw/gpu.txt"
}
pack() { tar czf "$out/raw.tgz" -C "$raw" .; }
# One xla_flags.py process (limit $1 s) at the time-to-95 shape, packed after.
xf() { timeout "$1" python "$src/benchmarks/xla_flags.py" --num-envs 2048 "${@:2}" >> "$log" 2>&1; pack; }
case "$part" in
  fresh)
    nvidia-smi --query-gpu=name,driver_version --format=csv,noheader > "$out/gpu.txt"
    timeout 250 python "$src/benchmarks/first_iteration.py" --skip-no-prebuild --out "$out/first_iteration.json" \
      > "$out/first_iteration.log" 2>&1
    export WARP_CACHE_PATH=${WARP_CACHE_PATH:-/tmp/warpcache}
    timeout 280 python "$src/benchmarks/env_throughput.py" --tasks DoorReach --impls warp \
      --graph-modes auto warp_staged none --batch-sizes 128 1024 8192 32768 \
      --out "$out/env_graph_modes.json" > "$out/env_graph_modes.log" 2>&1
    cat "$out/gpu.txt" "$out/first_iteration.md"; quiet "$out/env_graph_modes.log" | tail -20
    # The kernels this machine built, to carry to a fresh one and measure its first iteration with
    # them (a device call returns files of at most 16 MB each: split).
    tar czf /tmp/warp_cache.tgz -C "$WARP_CACHE_PATH" . && du -h /tmp/warp_cache.tgz \
      && split -b 15000000 -d /tmp/warp_cache.tgz "$out/warp_cache.tgz.part"
    ;;
  train)
    # As run on 2026-12-24 (docs/benchmarks.md), every result kept in one tarball (a call returns
    # at most eight files).
    export WARP_CACHE_PATH=${WARP_CACHE_PATH:-/tmp/warpcache}
    raw="$out/raw"; log="$out/train.log"; mkdir -p "$raw"
    timeout 100 python "$src/benchmarks/env_throughput.py" --tasks DoorReach --impls warp --graph-modes warp_staged none \
      --batch-sizes 128 1024 --out "$raw/env_graph_modes2.json" >> "$log" 2>&1
    timeout 80 python "$src/benchmarks/profile_iteration.py" --algo trpo --num-envs 16 --seeds 8 \
      --out "$raw/profile_trpo_16x8.json" >> "$log" 2>&1
    timeout 80 python "$src/benchmarks/profile_iteration.py" --algo ppo --num-envs 4096 --set num_minibatches=32 \
      --out "$raw/profile_ppo_4096.json" >> "$log" 2>&1
    timeout 100 python "$src/benchmarks/train_graph_modes.py" --algo trpo --num-envs 16 --seeds 8 --graph-modes "$mode" \
      --out "$raw/train_trpo_16x8.json" >> "$log" 2>&1
    timeout 80 python "$src/benchmarks/env_throughput.py" --tasks DoorOpen --impls warp --batch-sizes 32768 65536 \
      --out "$raw/env_door_open.json" >> "$log" 2>&1
    XLA_FLAGS=--xla_gpu_autotune_level=0 timeout 70 python "$src/benchmarks/profile_iteration.py" --algo ppo \
      --num-envs 4096 --set num_minibatches=32 --out "$raw/profile_ppo_4096_autotune0.json" >> "$log" 2>&1
    tar czf "$out/raw.tgz" -C "$raw" .
    quiet "$log" | grep -v "^{" | tail -45
    ;;
  carried)
    tgz=${3:?the carried cache: a .tgz of the --cache-dir of warp_cache_aot.py}
    nvidia-smi --query-gpu=name,driver_version --format=csv,noheader > "$out/gpu.txt"
    seed=$(mktemp -d) && tar xzf "$tgz" -C "$seed"
    timeout 250 python "$src/benchmarks/first_iteration.py" --skip-no-prebuild --seed-cache "$seed" \
      --out "$out/first_iteration_carried.json" > "$out/first_iteration_carried.log" 2>&1
    cat "$out/gpu.txt" "$out/first_iteration_carried.md"
    ;;
  copies)
    staged copies
    prof() {
      timeout 150 python "$src/benchmarks/profile_iteration.py" --algo trpo --num-envs 16 --seeds 8 "$@" >> "$log" 2>&1
      pack
    }
    (cd "$src" && timeout 150 python -m pytest -q -o addopts="" -p no:cacheprovider tests/test_warp_substeps.py) >> "$log" 2>&1
    tail -1 "$log"
    python "$src/benchmarks/ffi_callback_overhead.py" --out "$raw/ffi_callback_overhead.json" >> "$log" 2>&1
    prof --fused-substeps on --out "$raw/profile_trpo_16x8.json" --hlo-out "$raw/profile_trpo_16x8.hlo.txt.gz"
    prof --fused-substeps off --out "$raw/profile_trpo_16x8_substep_calls.json"
    XLA_FLAGS=--xla_gpu_enable_command_buffer= prof --out "$raw/profile_trpo_16x8_no_command_buffers.json"
    prof --graph-mode warp_staged --out "$raw/profile_trpo_16x8_warp_staged.json"
    prof --unroll-length 16 --out "$raw/profile_trpo_16x8_unroll16.json"
    for f in on off; do
      timeout 150 python "$src/benchmarks/profile_iteration.py" --algo ppo --num-envs 4096 --set num_minibatches=32 \
        --fused-substeps $f --out "$raw/profile_ppo_4096_fused_$f.json" >> "$log" 2>&1
      pack
    done
    grep "per env step at" "$log"
    for f in "$raw"/*.md; do echo "== $f"; head -3 "$f" | tail -1; grep -A4 "^| copy | op" "$f"; done
    grep -h "ms per env step" "$raw"/*.md
    ;;
  targets)
    # Time to 95 % (PPO, improved PPO; JAX cache empty, then warm) with XLA's options as the
    # `compile` part chose them on this machine (/tmp/door_rl_xla_variant; the default without it).
    staged targets
    v=$(cat /tmp/door_rl_xla_variant 2>/dev/null || echo default)
    flags=$(cd "$src/benchmarks" && python -c "from xla_flags import VARIANTS; print(VARIANTS['$v'])") || flags=""
    echo "XLA variant: $v ($flags)" >> "$log"
    # Steps to 95 % with 8 seeds x 2,048 worlds (docs/paper_comparison.md): PPO 4.7 M, improved PPO
    # (per-decision) 3.9 M per seed; the totals leave room for one seed's spread.
    # PPO's JAX cache is kept: brought back (split, as the Warp cache) it can be carried to the
    # next machine, where `targets OUT JAX_CACHE.tgz` measures the first run with it carried.
    jc=$(mktemp -d)
    if [ -n "${3:-}" ] && [ "$3" != auto ]; then tar xzf "$3" -C "$jc"; fi
    XLA_FLAGS="$flags" timeout 170 python "$src/benchmarks/time_to_success.py" --algo ppo --total-steps 8000000 \
      --jax-cache-dir "$jc" --out "$raw/time_to_95_ppo_$v.json" >> "$log" 2>&1; pack
    du -sh "$jc" >> "$log"
    # (a call brings back at most eight files of at most 16 MB: five parts at most, beside the rest)
    tar czf /tmp/jax_cache_ppo.tgz -C "$jc" . && du -h /tmp/jax_cache_ppo.tgz >> "$log" \
      && [ "$(stat -c %s /tmp/jax_cache_ppo.tgz)" -le 75000000 ] \
      && split -b 15000000 -d /tmp/jax_cache_ppo.tgz "$out/jax_cache_ppo.tgz.part"
    # Improved PPO compiled for 28.8 s in its 6 M-step run on 2026-12-24 (H100) against 17.0 s as
    # xla_flags.py's 2-iteration program; that run's 91 iterations were not a multiple of the
    # 8-iteration chunk, so its chunk was the masked one (a `cond` per iteration). 96 iterations
    # (6,291,456 steps) make it the plain scan: the same run but for that, to tell whether the
    # masked chunk is what costs the 12 s.
    XLA_FLAGS="$flags" timeout 160 python "$src/benchmarks/time_to_success.py" --algo improved_ppo \
      --total-steps 6291456 --out "$raw/time_to_95_improved_ppo_$v.json" >> "$log" 2>&1; pack
    cat "$raw/gpu.txt" "$raw"/*.md 2>/dev/null; quiet "$log" | grep -v "^{" | tail -30
    ;;
  throughput)
    # DoorOpen env-only at 32,768-131,072 worlds; training vs rollout-only vs Brax at the worlds of
    # $3 (TRAIN_WORLDS[,...], default 4096,32768; 16,384 too took ~9.5 minutes on an H100).
    staged throughput
    timeout 100 python "$src/benchmarks/env_throughput.py" --tasks DoorOpen --impls warp --batch-sizes 32768 65536 \
      --out "$raw/env_door_open.json" >> "$log" 2>&1; pack
    # MuJoCo Warp allocates outside JAX's pool, and JAX keeps 75 % of the card: on an 80 GB H100
    # 131,072 worlds failed in Warp's allocation until preallocation was off (2026-12-24).
    XLA_PYTHON_CLIENT_PREALLOCATE=false timeout 100 python "$src/benchmarks/env_throughput.py" --tasks DoorOpen \
      --impls warp --batch-sizes 131072 --out "$raw/env_door_open_131072.json" >> "$log" 2>&1; pack
    # Brax's trainer builds MuJoCo Warp kernels of its own (its env is not ours batched; 2026-12-24's
    # H100 call cut it at 150 s while it built them), hence the longer limit.
    for n in $(echo "${3:-4096,32768}" | tr , ' '); do
      timeout 240 python "$src/benchmarks/train_throughput.py" --env DoorReach --num-envs "$n" --iterations 10 \
        --out "$raw/train_throughput_DoorReach_$n.json" >> "$log" 2>&1; pack
    done
    cat "$raw/gpu.txt" "$raw"/*.md 2>/dev/null; quiet "$log" | grep -v "^{" | tail -30
    ;;
  compile)
    # XLA's compile options at the time-to-95 shape (DoorReach, 1 seed x 2,048 worlds, 32
    # minibatches x 4 epochs): each learner with the default and the candidates below; the variant
    # that ran all three as fast is left in /tmp/door_rl_xla_variant for the `targets` part.
    # (DoorOpen's env step profiled: `env_throughput.py --tasks DoorOpen --impls warp --batch-sizes
    # 32768 --profile`, run in this part on 2026-12-24.)
    staged compile
    # (2026-12-24, H100: autotune1 saved 1 s, cublas_autotune0 ran 5 % slower, cublas failed for
    # TRPO and improved PPO; so now cuBLAS without its Lt interface for all three, and cublas again
    # for PPO, to compare. XLA's switch for compiling its LLVM module on several threads,
    # --xla_gpu_enable_llvm_module_compilation_parallelism, is an unknown flag to jax 0.11.2's XLA
    # (H200, 2026-12-24).) Measured that night (H100): cuBLAS without Lt saved 3.2-3.6 s for PPO and
    # improved PPO and failed in TRPO at run time like cuBLAS only, so the chosen variant stays
    # the default.
    xf 200 --algos ppo --variants default cublas_legacy cublas --set num_minibatches=32 --out "$raw/xla_flags_ppo.json"
    xf 120 --algos improved_ppo --variants default cublas_legacy --set num_minibatches=32 \
      --out "$raw/xla_flags_improved_ppo.json"
    xf 110 --algos trpo --variants default cublas_legacy --out "$raw/xla_flags_trpo.json"
    # Kept only if it ran every algorithm as fast (a variant can fail at run time for one of them).
    python "$src/benchmarks/xla_flags.py" --out "$raw/xla_flags_chosen.json" --choose-from \
      "$raw/xla_flags_ppo.json" "$raw/xla_flags_improved_ppo.json" "$raw/xla_flags_trpo.json" \
      > /tmp/door_rl_xla_variant 2>> "$log" || echo default > /tmp/door_rl_xla_variant
    echo "chosen for all: $(cat /tmp/door_rl_xla_variant)" >> "$log"; pack
    cat "$raw/gpu.txt" "$raw"/*.md 2>/dev/null; quiet "$log" | grep -v "^{" | tail -40
    ;;
  start)
    # A first run's start-up with the chunk compiled on a background thread while the state is
    # built (door_rl.training.loop), against the same run with it off. Predicted before the first
    # measurement (from 2026-12-24's H100 runs): the time to the first chunk drops by about the 6 s
    # that JAX's warm cache took off the non-chunk start-up. (Measured on an H200 the same day:
    # 67.1 -> 58.1 s; docs/benchmarks.md.) Each run takes about 100 s on a slow host: hence 150 s.
    staged start
    for o in 0 1; do  # the background compile off (as before), then on (the default)
      DOOR_RL_OVERLAP_COMPILE=$o timeout 150 python "$src/benchmarks/time_to_success.py" --algo ppo \
        --total-steps 8000000 --first-only --out "$raw/time_to_95_ppo_overlap$o.json" >> "$log" 2>&1; pack
    done
    cat "$raw/gpu.txt" "$raw"/*.md 2>/dev/null; quiet "$log" | grep -v "^{" | tail -30
    ;;
  jax)
    # impl="jax" env-only rows, each (task, worlds) in its own process with its own limit (each
    # compiled for 65-103 s on an H100 and an H200, 2026-12-24, where the four rows of
    # docs/benchmarks.md were measured). $3: which, as TASK:WORLDS[,TASK:WORLDS...]; by default
    # DoorOpen at 32,768 worlds.
    staged jax
    for tw in $(echo "${3:-DoorOpen:32768}" | tr , ' '); do
      task=${tw%%:*}; worlds=${tw##*:}
      timeout 200 python "$src/benchmarks/env_throughput.py" --tasks "$task" --impls jax --batch-sizes "$worlds" \
        --out "$raw/env_jax_${task}_$worlds.json" >> "$log" 2>&1; pack
    done
    cat "$raw/gpu.txt"; quiet "$log" | grep -v "^{" | tail -20
    ;;
  *) echo "unknown part $part (fresh, carried, train, targets, throughput, compile, start, jax or copies)"; exit 2 ;;
esac
ls -la "$out"
