#!/usr/bin/env bash
# The pending GPU measurements of the main command, in one call, with results as JSON under
# $OUT (default runs/gpu). Run from the repository root on a CUDA machine with mujoco,
# mujoco-mjx (and warp) importable:
#
#   bash experiments/gpu_measure.sh warp    # impl=warp twice: cold caches, then warm (moonshot)
#   bash experiments/gpu_measure.sh scripted [jax warp]   # the scripted grasp on 1,000 held-out
#                                           # resets and 1,000 at the corners of the reset box,
#                                           # each replayed on the native backend: success, and
#                                           # the target's rise within 5 mm of native
#   bash experiments/gpu_measure.sh profile [jax warp]    # where an iteration's time goes
#                                           # (profile_train.py) at 2,048 and 16,384 scenes
#   bash experiments/gpu_measure.sh jax     # impl=jax
#   bash experiments/gpu_measure.sh all     # both (about 10 minutes on one H100)
#   bash experiments/gpu_measure.sh schedules   # impl=jax with the GPU update schedule (the
#                                           # default on a GPU), cold then warm caches
#   bash experiments/gpu_measure.sh cpu_schedule   # impl=jax with --schedule cpu: the baseline
#   bash experiments/gpu_measure.sh schedule_native 515-519   # the GPU update schedule's sample
#                                           # efficiency: those seeds on the native backend on the
#                                           # machine's CPU cores, all at once (seeds.py --jobs);
#                                           # summaries and metrics to $OUT/schedule_native/
#   bash experiments/gpu_measure.sh jax --total-steps 4000000   # warp, jax and all pass any
#                                           # further arguments to train.py
#   bash experiments/gpu_measure.sh brax    # brax's own PPO (Playground's manipulation config,
#                                           # 20 M env steps) and SAC (2 M), reward-only references
#   bash experiments/gpu_measure.sh brax sac    # one of them (ppo or sac)
#   bash experiments/gpu_measure.sh seeds NAME 1-8 [train.py flags]   # K seeds of one
#                                           # configuration vmapped in one MJX run (impl=jax);
#                                           # each seed's summary, metrics and policy.npz in
#                                           # $OUT/seeds_NAME_1-8.tgz, to unpack into
#                                           # runs/seeds/NAME for `experiments/seeds.py
#                                           # --skip-existing` to table
#   bash experiments/gpu_measure.sh runs NAME 1-3 [train.py flags]   # one train.py process per
#                                           # seed (any impl; warp by default on a GPU): each
#                                           # seed's summary, metrics and policy.npz in
#                                           # $OUT/NAME/s<seed>, to copy into runs/seeds/NAME for
#                                           # `experiments/seeds.py --skip-existing` to table
#   bash experiments/gpu_measure.sh native16k   # the default at 16,384 scenes, native backend on
#                                               # the machine's CPU cores, 36 M env steps (138
#                                               # updates, as many as 4.5 M at 2,048); a call
#                                               # that stops early is continued by the next one
#
# Each run is `python experiments/train.py --num-envs 2048 --impl <impl>` at its defaults; its
# summary.json (time-to-95 %, final evaluation, wall-clock, card) goes to $OUT/<name>.json, its
# metrics to $OUT/<name>_metrics.jsonl, the kept policy to $OUT/<name>_policy.npz (for
# `python experiments/evaluate.py` in plain MuJoCo) and the console to $OUT/<name>.log. "warm" reuses warp's kernel cache and JAX's compilation cache
# written by "cold" on the same machine; the cold run's times are reported apart.
set -uo pipefail
what=${1:-all}
train_flags=("${@:2}")  # for warp, jax and all: passed on to train.py
out=${OUT:-runs/gpu}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"  # the package from this checkout, installed or not
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader > "$out/card.txt" 2>&1

run() {
  local name=$1; shift
  local dir=/tmp/mjx_grasp_gpu/$name
  if [ "${RESUME:-0}" = 1 ] && [ -d "$dir/ckpt" ]; then
    set -- "$@" --resume
  else
    rm -rf "$dir"
  fi
  local t0; t0=$(date +%s)
  python experiments/train.py --num-envs 2048 --out "$dir" --no-progress "$@" >> "$out/$name.log" 2>&1
  local rc=$?
  local t1; t1=$(date +%s)
  cp "$dir/metrics.jsonl" "$out/${name}_metrics.jsonl" 2>/dev/null
  cp "$dir/policy.npz" "$out/${name}_policy.npz" 2>/dev/null
  python - "$dir/summary.json" "$out/$name.json" "$rc" "$((t1 - t0))" "$*" <<'PY'
import json, sys
src, dst, rc, wall, flags = sys.argv[1:]
try:
    summary = json.load(open(src))
except OSError:
    summary = {}
summary.update(exit_code=int(rc), command_wall_s=float(wall),
               command=f"python experiments/train.py --num-envs 2048 {flags}")
json.dump(summary, open(dst, "w"), indent=2)
t = summary.get("time_to_target") or {}
print(f"{dst}: exit {rc}, {float(wall):.0f} s, success {summary.get('success_rate')}, "
      f"collisions {summary.get('collision_rate')}, time-to-95 {t.get('env_steps')} steps "
      f"/ {t.get('train_s')} s")
PY
}

if [ "$what" = warp ] || [ "$what" = all ]; then
  run warp_cold --impl warp "${train_flags[@]}"
  run warp_warm --impl warp "${train_flags[@]}"
fi
if [ "$what" = scripted ]; then
  for impl in ${2:-jax warp}; do
    for set in held_out boundary; do
      flag=(); [ "$set" = boundary ] && flag=(--boundary)
      python experiments/scripted_check.py --impl "$impl" --num-envs 1000 --seed 123 --parity \
        "${flag[@]}" --out "$out/scripted_${impl}_$set.json" > "$out/scripted_${impl}_$set.log" 2>&1
      echo "scripted $impl $set: exit $?"; tail -3 "$out/scripted_${impl}_$set.log"
    done
  done
fi
if [ "$what" = profile ]; then
  for impl in ${2:-jax warp}; do
    for n in 2048 16384; do
      python experiments/profile_train.py --impl "$impl" --num-envs "$n" --repeats 3 \
        --parts iteration rollout update env_step physics policy \
        --out "$out/profile_${impl}_$n.json" > "$out/profile_${impl}_$n.log" 2>&1
      echo "profile $impl $n: exit $?"; tail -8 "$out/profile_${impl}_$n.log"
    done
  done
fi
if [ "$what" = jax ] || [ "$what" = all ]; then
  run jax --impl jax "${train_flags[@]}"
fi
if [ "$what" = schedules ]; then
  cache=/tmp/mjx_grasp_gpu/jax_cache
  rm -rf "$cache"
  run jax_gpu_schedule_cold --impl jax --compile-cache "$cache" "${train_flags[@]}"
  run jax_gpu_schedule_warm --impl jax --compile-cache "$cache" "${train_flags[@]}"
fi
if [ "$what" = schedule_native ]; then
  seeds=${2:-515-519}
  n=$(python -c "from mjx_grasp.study.seeds import parse_seeds; print(len(parse_seeds('$seeds')))")
  python experiments/seeds.py --name gpu_schedule_native --seeds "$seeds" --jobs "$n" \
    --skip-existing --runs /tmp/mjx_grasp_gpu/seeds --results "$out" \
    -- --num-envs 2048 --backend native --schedule gpu "${@:3}" > "$out/schedule_native.log" 2>&1
  for d in /tmp/mjx_grasp_gpu/seeds/gpu_schedule_native/s*; do
    mkdir -p "$out/schedule_native/$(basename "$d")"
    cp "$d/summary.json" "$d/metrics.jsonl" "$d/train.log" "$out/schedule_native/$(basename "$d")/" 2>/dev/null
  done
  tail -5 "$out/schedule_native.log"
fi
if [ "$what" = cpu_schedule ]; then
  run jax_cpu_schedule --impl jax --schedule cpu "${train_flags[@]}"
fi
if [ "$what" = brax ]; then
  for algo in ${2:-ppo sac}; do
    dir=/tmp/mjx_grasp_gpu/brax_$algo
    rm -rf "$dir"
    t0=$(date +%s)
    python experiments/train_brax_$algo.py --out "$dir" --seed 0 > "$out/brax_$algo.log" 2>&1
    echo "brax_$algo: exit $?, $(( $(date +%s) - t0 )) s" | tee -a "$out/brax.txt"
    cp "$dir/summary.json" "$out/brax_$algo.json" 2>/dev/null
    cp "$dir/metrics.jsonl" "$out/brax_${algo}_metrics.jsonl" 2>/dev/null
  done
fi
if [ "$what" = seeds ]; then
  name=$2; seeds=$3; shift 3
  dir=/tmp/mjx_grasp_gpu/seeds_${name}_$seeds
  rm -rf "$dir"
  t0=$(date +%s)
  python experiments/train.py --seeds "$seeds" --impl jax --num-envs 2048 --no-progress \
    --out "$dir/s{seed}" "$@" > "$out/seeds_${name}_$seeds.log" 2>&1
  echo "seeds $name $seeds: exit $?, $(( $(date +%s) - t0 )) s" | tee -a "$out/seeds.txt"
  # one file back for all the seeds: mkdir -p runs/seeds/NAME && tar xzf seeds_NAME_K.tgz -C runs/seeds/NAME
  (cd "$dir" && tar czf "$out/seeds_${name}_$seeds.tgz" s*/summary.json s*/evaluation.json \
    s*/metrics.jsonl s*/policy.npz 2>/dev/null)
fi
if [ "$what" = runs ]; then
  name=$2; seeds=$3; shift 3
  for seed in $(python -c "from mjx_grasp.study.seeds import parse_seeds; print(*parse_seeds('$seeds'))"); do
    dir=/tmp/mjx_grasp_gpu/runs/$name/s$seed
    rm -rf "$dir"
    mkdir -p "$(dirname "$dir")"
    t0=$(date +%s)
    python experiments/train.py --num-envs 2048 --seed "$seed" --out "$dir" --no-progress "$@" \
      > "$dir.log" 2>&1
    rc=$?
    mkdir -p "$out/$name/s$seed"
    cp "$dir"/{summary.json,metrics.jsonl,policy.npz,evaluation.json} "$out/$name/s$seed/" 2>/dev/null
    cp "$dir.log" "$out/$name/s$seed/train.log"
    python - "$out/$name/s$seed/summary.json" "$(( $(date +%s) - t0 ))" <<'PY'
import json, sys
try:
    s = json.load(open(sys.argv[1]))
except OSError:
    sys.exit(0)
s["command_wall_s"] = float(sys.argv[2])
json.dump(s, open(sys.argv[1], "w"), indent=2)
PY
    echo "runs $name seed $seed: exit $rc, $(( $(date +%s) - t0 )) s"
  done
fi
if [ "$what" = native16k ]; then
  RESUME=1 run native_16384 --backend native --num-envs 16384
fi
cat "$out/card.txt"
