#!/usr/bin/env bash
# One GPU session of hopper on the device machine (see docs/gpu.md).
#
#   bash scripts/gpu_session.sh setup       install the carried Warp wheel (.warp1-6), hopper's
#                                           wheel (.whl) and the carried kernel cache (.wcache)
#   bash scripts/gpu_session.sh tests       tests/test_cuda.py
#   bash scripts/gpu_session.sh suite       scripts/gpu_suite.py (correctness + bench speed)
#   bash scripts/gpu_session.sh campaigns   start the first session's campaigns in the background (setsid)
#   bash scripts/gpu_session.sh campaigns2  the second session's: finish archive/in_progress, N = 200 at g = 3e-3
#   bash scripts/gpu_session.sh base        bench speed of the carried baseline wheel (.whlbase) at 1024 x 800
#   bash scripts/gpu_session.sh variant DIR the same for the wheel in DIR (a build with one constant changed)
#   bash scripts/gpu_session.sh ab R SPEC.. R rounds of `variant` over SPECs TAG:DIR[:ENV=V,...] (ab.log)
#   bash scripts/gpu_session.sh campaigns3  the third's: the 800-particle grid again (from its checkpoints),
#                                           200 particles at g = 1e-3 with the implicit method (dt 10)
#   bash scripts/gpu_session.sh campaigns5  800 particles at g = 1e-3 and 3e-3 (implicit, 60 trials per w/d)
#   bash scripts/gpu_session.sh sitting6 S  stage-variant A/B (VARIANTS: wheel folders), kernel times, then campaigns5
#   bash scripts/gpu_session.sh sitting8 S  block-per-trial A/B (VARIANTS: WHEEL[:ENV]), CUDA tests, then campaigns8
#   bash scripts/gpu_session.sh campaigns8  Fig. 5 at 800 particles (1,000 trials per w/d) beside campaigns5
#   bash scripts/gpu_session.sh sitting9 S  eager-load / launch-bounds / 128-thread-block A/B (VARIANTS: WHEEL[:ENV,ENV]), probes (PROBES=0: none), then campaigns9
#   bash scripts/gpu_session.sh campaigns9  Fig. 5's w/d grown in archive/gpu_N800_g1e-2.h5 (FIG5_TRIALS per w/d) beside campaigns5
#   bash scripts/gpu_session.sh more NAME W G DT  one more implicit 200-particle sweep (100 trials per w/d)
#   bash scripts/gpu_session.sh wait S      wait up to S seconds (less if all campaigns end), then snapshot
#   bash scripts/gpu_session.sh ckpt        (a call carrying .ckpt) stash mid-trial checkpoints for campaigns5
#   bash scripts/gpu_session.sh snapshot    everything so far -> $OUT/session.tgz.NN (<= 15 MB parts)
#
# Campaigns resume (hopper sweep --resume) from whatever /tmp/camp holds, so a
# later call on the same warm machine continues them; finished trials are merged
# into the archives or sit in their .shards folders, both in the snapshot.
set -u
ROOT=$(pwd)
SELF="$ROOT/scripts/gpu_session.sh"  # not $0: subcommands cd to /tmp/camp first
CAMP=/tmp/camp
mkdir -p "$CAMP"
[ -f /tmp/hopper-env.sh ] && . /tmp/hopper-env.sh

HOP=${HOP:-/tmp/site/bin/hopper}

case "${1:-}" in
setup)
  set -e
  bash .warp0/install.sh
  python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl
  mkdir -p /tmp/wcache && { [ -d .wcache ] && cp -r .wcache/. /tmp/wcache/ || true; }
  cat > /tmp/hopper-env.sh <<EOF
export PYTHONPATH=/tmp/site:/tmp/warp-site
export WARP_CACHE_PATH=/tmp/wcache
export HOPPER_GIT_COMMIT=$(cat .commit 2>/dev/null || echo unknown)
export PYTHONUNBUFFERED=1
EOF
  . /tmp/hopper-env.sh
  nvidia-smi --query-gpu=name,memory.total,clocks.max.sm,clocks.max.memory,driver_version --format=csv | tee "$CAMP/nvidia_smi.csv"
  $HOP --help > /dev/null && echo "hopper ok ($HOPPER_GIT_COMMIT)"
  ;;
tests)
  # from /tmp, so that the repository's ./hopper (no kernels inside) does not shadow the wheel
  (cd /tmp && python3 -m pytest -q -p no:cacheprovider "$ROOT/tests/test_cuda.py" 2>&1) | tee "$CAMP/test_cuda.log"
  ;;
suite)
  # suite [SECONDS [--only=section,...]]
  timeout "${2:-330}" python3 scripts/gpu_suite.py "$CAMP/suite" --quick ${3:-} 2>&1 | tee "$CAMP/suite.log"
  ;;
campaigns2)
  # the second session's plan (docs/gpu.md): finish the 800-particle g = 1e-2 grid
  # from the committed shard, and 200 particles at g = 3e-3
  cd "$CAMP"
  cp -r "$ROOT/archive/in_progress/paper_g1e-2.h5" "$ROOT/archive/in_progress/paper_g1e-2.h5.shards" "$CAMP/"
  common=(--device cuda --solver lagged --resume)
  setsid nohup bash -c "
    $HOP sweep ${common[*]} --w-over-d 1.25,1.4,1.6,1.8,2.0,2.2,2.4 --g 1e-2 --trials 100 --seed 2028 --out $CAMP/paper_g1e-2.h5
  " > "$CAMP/queue2.log" 2>&1 < /dev/null &
  setsid nohup bash -c "
    $HOP sweep ${common[*]} --w-over-d 1.6,1.8,2.0,2.2,2.4,2.6,2.8 --g 3e-3 --trials 100 --particles 200 --seed 2032 --out $CAMP/N200_g3e-3.h5
  " > "$CAMP/queue1.log" 2>&1 < /dev/null &
  sleep 2
  echo "started: $(pgrep -fc 'hopper sweep') sweeps"
  ;;
base)
  # the previous commit's wheel, benchmarked in the same sitting as suite's bench_core
  bash "$SELF" variant .whlbase "${2:-120}" lagged,exact
  ;;
variant)
  # variant DIR [SECONDS [SOLVERS]]: bench speed (1024 x 800, lagged unless SOLVERS) of the wheel in DIR,
  # e.g. a build of this tree with one constant changed (its kernels in .wcache too)
  name=$(basename "$2")${TAG:-} stamp=$(date +%H%M%S)  # each run its own files (a variant may run twice)
  python3 -m pip install -q --no-index --no-deps --no-compile --target "/tmp/site$name" "$2"/*.whl
  (cd /tmp && PYTHONPATH="/tmp/site$name:/tmp/warp-site" timeout "${3:-120}" "/tmp/site$name/bin/hopper" bench speed --device cuda \
     --particles 800 --trials "${TRIALS:-1024}" --solvers "${4:-lagged}" --steps "${STEPS:-200}" --out "$CAMP/bench${name}_$stamp") 2>&1 | tail -n 12 | tee "$CAMP/bench${name}_$stamp.log"
  ;;
ab)
  # ab ROUNDS TAG:DIR[:ENV=V,...] ...: `variant` (STEPS steps) of each spec in turn, ROUNDS times,
  # one line each in $CAMP/ab.log (same-sitting A/B of wheels and environment knobs)
  rounds=$2; shift 2
  for r in $(seq "$rounds"); do
    for spec in "$@"; do
      IFS=: read -r tag dir envs <<< "$spec"
      line=$(env ${envs//,/ } TAG="_$tag" bash "$SELF" variant "$dir" 45 2>&1 | grep 'particle-steps/s$')
      echo "$(date +%H:%M:%S) $tag ${envs:-} $line" | tee -a "$CAMP/ab.log"
    done
  done
  ;;
campaigns3)
  # the third session's plan (docs/gpu.md): the 800-particle g = 1e-2 grid from
  # archive/in_progress (shard and checkpoints), and the g-sweep at 200 particles
  # with the implicit method at g.dt <= 1e-2 (docs/numerics.md section 5)
  cd "$CAMP"
  cp -r "$ROOT/archive/in_progress/paper_g1e-2.h5" "$ROOT/archive/in_progress/paper_g1e-2.h5.shards" "$CAMP/"
  setsid nohup bash -c "
    $HOP sweep --device cuda --solver lagged --resume --w-over-d 1.25,1.4,1.6,1.8,2.0,2.2,2.4 --g 1e-2 --trials 100 --seed 2028 --out $CAMP/paper_g1e-2.h5
  " > "$CAMP/queue2.log" 2>&1 < /dev/null &
  bash "$SELF" more N200_g1e-3_implicit 1.8,2.0,2.2,2.4,2.6,2.8,3.0 1e-3 10
  ;;
campaigns5)
  # the GPU's campaigns since session 6 (docs/gpu.md): the paper's scene (800 particles)
  # at g = 1e-3 (implicit dt 10) and 3e-3 (implicit dt 3), 60 trials per w/d, both in
  # one GPU at once; the 200-particle g-sweep runs on the development machine's CPU
  # (3e-3 and 3e-4 done in session 6, 2 cores, < 1 h each)
  # resume what archive/in_progress holds (session 7: 6 min of both; their mid-trial
  # checkpoints, 28 MB, are not committed: carry .ckpt in a call of its own, `ckpt`)
  for n in gpu_N800_g1e-3_implicit gpu_N800_g3e-3_implicit; do
    if [ ! -e "$CAMP/$n.h5" ] && [ -e "$ROOT/archive/in_progress/$n.h5" ]; then
      cp -r "$ROOT/archive/in_progress/$n.h5" "$ROOT/archive/in_progress/$n.h5.shards" "$CAMP/"
      [ -d "/tmp/ckpt/$n.h5.shards" ] && cp /tmp/ckpt/$n.h5.shards/*.ckpt "$CAMP/$n.h5.shards/"
    fi
  done
  (cd "$CAMP" && setsid nohup bash -c "
    $HOP sweep --device cuda --integrator implicit --dt 10 --resume --w-over-d 1.8,2.0,2.2,2.4,2.6,2.8,3.0 --g 1e-3 --trials 60 --seed 2050 --out $CAMP/gpu_N800_g1e-3_implicit.h5
  " > "$CAMP/queue_N800.log" 2>&1 < /dev/null &)
  (cd "$CAMP" && setsid nohup bash -c "
    $HOP sweep --device cuda --integrator implicit --dt 3 --resume --w-over-d 1.6,1.8,2.0,2.2,2.4,2.6,2.8 --g 3e-3 --trials 60 --seed 2051 --out $CAMP/gpu_N800_g3e-3_implicit.h5
  " > "$CAMP/queue_N800_g3e-3.log" 2>&1 < /dev/null &)
  sleep 2
  echo "started: $(pgrep -fc 'hopper sweep') sweeps"
  ;;
sitting6)
  # sitting6 [SECONDS]: the sixth session's plan (docs/gpu.md), ending within SECONDS of its start:
  # the A/B of the stage variants at 1024 x 800 (the HEAD wheel first and last), the per-kernel
  # times and chunk profile, then campaigns5 until the end; bench.tgz in $OUT after each bench
  limit=${2:-560}
  bash "$SELF" setup || exit 1
  for v in ${VARIANTS:-.whl .whlv/stageonly .whlv/lastonly .whlv/unfused .whl .whlv/stageonly}; do
    [ -d "$v" ] && STEPS=1000 bash "$SELF" variant "$v" 45
    tar czf "$OUT/bench.tgz" -C /tmp camp
  done
  # per-kernel times (a few seconds); chunk_profile apart: it did not finish in 100 s (session 7)
  timeout 60 python3 scripts/gpu_suite.py "$CAMP/suite" --quick --only=bandwidth_probe 2>&1 | tail -n 20
  [ $((limit - SECONDS)) -gt 300 ] && timeout 120 python3 scripts/gpu_suite.py "$CAMP/suite_chunks" --quick --only=chunk_profile 2>&1 | tail -n 20
  [ -d /tmp/sitequad ] && PYTHONPATH=/tmp/sitequad:/tmp/warp-site timeout 40 \
    python3 scripts/gpu_suite.py "$CAMP/suite_quad" --quick --only=bandwidth_probe 2>&1 | tail -n 8
  tar czf "$OUT/bench.tgz" -C /tmp camp
  # campaigns only where some minutes are left (a short sitting is the A/B alone)
  [ $((limit - SECONDS)) -gt 150 ] || exit 0
  bash "$SELF" campaigns5
  bash "$SELF" wait $((limit - SECONDS - 20))
  ;;
sitting8)
  # sitting8 [SECONDS]: session 8's plan (docs/gpu.md), ending within SECONDS of its start: the
  # block-per-trial A/B at 1024 x 800 (WHEEL[:ENV] entries of VARIANTS), the CUDA tests (block
  # against per-particle on CUDA among them), then campaigns8 until the end
  limit=${2:-560}
  bash "$SELF" setup || exit 1
  for v in ${VARIANTS:-.whl .whl:HOPPER_BLOCK_STEPS=0 .whlv/block80 .whlv/blocknone .whlv/stageonly:HOPPER_BLOCK_STEPS=0 .whl .whl:HOPPER_BLOCK_STEPS=0}; do
    dir=${v%%:*} envv=
    [ "$dir" != "$v" ] && envv=${v#*:}
    [ -d "$dir" ] && env $envv TAG="${envv:+_staged}" STEPS=1000 bash "$SELF" variant "$dir" 45
    tar czf "$OUT/bench.tgz" -C /tmp camp
  done
  timeout 150 bash "$SELF" tests | tail -n 5
  tar czf "$OUT/bench.tgz" -C /tmp camp
  [ $((limit - SECONDS)) -gt 150 ] || exit 0
  bash "$SELF" campaigns8
  bash "$SELF" wait $((limit - SECONDS - 20))
  ;;
sitting9)
  # sitting9 [SECONDS]: session 9's plan (docs/gpu.md), ending within SECONDS of its start: the
  # A/B at 800 particles (WHEEL[:ENV,ENV] entries of VARIANTS; TRIALS=792 for a whole number of
  # the 160-thread block kernel's waves), then campaigns9 until the end
  limit=${2:-560}
  bash "$SELF" setup || exit 1
  for v in ${VARIANTS:-.whl .whlv/s9l7 .whlv/eager .whlv/eagers9l7 .whlv/l7 .whlv/s9 .whlv/prefu .whlv/block128:HOPPER_BLOCK_STEPS=1 .whlv/eagerlb5 .whlv/eagerblock128:HOPPER_BLOCK_STEPS=1 .whl:HOPPER_BLOCK_STEPS=1,TRIALS=792 .whl:TRIALS=792 .whl .whlv/s9l7 .whlv/eager .whlv/eagers9l7}; do
    dir=${v%%:*} envv=
    [ "$dir" != "$v" ] && envv=${v#*:}
    tag=$(printf '%s' "$envv" | tr -c 'A-Za-z0-9\n' '_')
    [ -d "$dir" ] && env ${envv//,/ } TAG="${tag:+_$tag}" STEPS=1000 bash "$SELF" variant "$dir" 45
    tar czf "$OUT/bench.tgz" -C /tmp camp
  done
  [ $((limit - SECONDS)) -gt 200 ] || exit 0  # a short sitting is the A/B alone
  if [ "${PROBES:-1}" = 1 ]; then  # PROBES=0: straight to the campaigns (~4 min of GPU kept)
  # per-kernel times (CUDA events) of HEAD and of the eager-load build
  timeout 60 python3 scripts/gpu_suite.py "$CAMP/suite" --quick --only=bandwidth_probe 2>&1 | tail -n 4
  [ -d /tmp/siteeager ] && PYTHONPATH=/tmp/siteeager:/tmp/warp-site timeout 60 \
    python3 scripts/gpu_suite.py "$CAMP/suite_eager" --quick --only=bandwidth_probe 2>&1 | tail -n 4
  # where the stage's warps wait, if Nsight Compute is on the machine (one launch of the stage)
  ncu=$(command -v ncu || ls /usr/local/cuda*/bin/ncu 2>/dev/null | head -n 1)
  echo "ncu: ${ncu:-none}"
  [ -n "$ncu" ] && timeout 90 "$ncu" --kernel-name regex:lagged_stage --launch-skip 40 --launch-count 1 \
    --section SpeedOfLight --section Occupancy --section WarpStateStats --section MemoryWorkloadAnalysis \
    --section SchedulerStats --section LaunchStats python3 scripts/gpu_suite.py "$CAMP/suite_ncu" --quick \
    --only=bandwidth_probe > "$CAMP/ncu_lagged_stage.txt" 2>&1; tail -n 5 "$CAMP/ncu_lagged_stage.txt" 2>/dev/null
  tar czf "$OUT/bench.tgz" -C /tmp camp
  fi
  [ $((limit - SECONDS)) -gt 150 ] || exit 0
  bash "$SELF" campaigns9
  bash "$SELF" wait $((limit - SECONDS - 20))
  ;;
campaigns9)
  # Fig. 5's three w/d grown inside the paper-scene archive at g = 1e-2 (100 trials each so far,
  # same campaign seed: the new trials are the next seeds of each condition), FIG5_TRIALS per w/d
  # at the w/d of FIG5_WD (1.6,1.8 alone in a short sitting: their slowest trial is ~2.2e6 steps, 1.25's 5.6e6)
  # in one launch that ends within a sitting, then campaigns5 (implicit, g = 1e-3 and 3e-3): after
  # it, not beside it, since processes time-slice the GPU and the launch's tail would wait
  [ -e "$CAMP/gpu_N800_g1e-2.h5" ] || cp "$ROOT/archive/gpu_N800_g1e-2.h5" "$CAMP/"
  (cd "$CAMP" && setsid nohup bash -c "
    $HOP sweep --device cuda --solver lagged --resume --w-over-d ${FIG5_WD:-1.25,1.6,1.8} --g 1e-2 --trials ${FIG5_TRIALS:-400} --seed 2028 --out $CAMP/gpu_N800_g1e-2.h5
    bash $SELF campaigns5
  " > "$CAMP/queue_fig5.log" 2>&1 < /dev/null &)
  sleep 2
  echo "started: $(pgrep -fc 'hopper sweep') sweeps"
  ;;
campaigns8)
  # Fig. 5 at the paper's scene (g = 1e-2, lagged RK4 dt 0.1: the block path), 1,000 trials
  # per w/d, one archive per w/d: 1.25 (quick clogs) then 1.8 in one queue, 1.6 in another,
  # beside campaigns5 (800 particles at g = 1e-3 and 3e-3, implicit)
  for n in gpu_N800_fig5_w1.25 gpu_N800_fig5_w1.6 gpu_N800_fig5_w1.8; do
    if [ ! -e "$CAMP/$n.h5" ] && [ -e "$ROOT/archive/in_progress/$n.h5" ]; then
      cp -r "$ROOT/archive/in_progress/$n.h5" "$ROOT/archive/in_progress/$n.h5.shards" "$CAMP/"
    fi
  done
  fig5="$HOP sweep --device cuda --solver lagged --resume --g 1e-2 --trials 1000"
  (cd "$CAMP" && setsid nohup bash -c "
    $fig5 --w-over-d 1.25 --seed 2041 --out $CAMP/gpu_N800_fig5_w1.25.h5
    $fig5 --w-over-d 1.8 --seed 2043 --out $CAMP/gpu_N800_fig5_w1.8.h5
  " > "$CAMP/queue_fig5a.log" 2>&1 < /dev/null &)
  (cd "$CAMP" && setsid nohup bash -c "
    $fig5 --w-over-d 1.6 --seed 2042 --out $CAMP/gpu_N800_fig5_w1.6.h5
  " > "$CAMP/queue_fig5b.log" 2>&1 < /dev/null &)
  bash "$SELF" campaigns5
  ;;
more)
  # more NAME W_OVER_D G DT: 200 particles, implicit, 100 trials per w/d, seed from NAME
  cd "$CAMP"
  seed=$(( $(printf '%s' "$2" | cksum | cut -d' ' -f1) % 100000 ))
  setsid nohup bash -c "
    $HOP sweep --device cuda --integrator implicit --dt $5 --resume --w-over-d $3 --g $4 --trials 100 --particles 200 --seed $seed --out $CAMP/$2.h5
  " > "$CAMP/queue_$2.log" 2>&1 < /dev/null &
  sleep 2
  echo "started: $(pgrep -fc 'hopper sweep') sweeps"
  ;;
campaigns)
  cd "$CAMP"
  common=(--device cuda --solver lagged --resume)
  # 1: the committed CPU stand-ins again on CUDA (same seeds: a per-trial comparison),
  #    then 200 particles at g = 1e-2 (N-dependence) and at g = 1e-3 (lower g)
  setsid nohup bash -c "
    $HOP sweep ${common[*]} --w-over-d 1.0,1.2,1.4,1.6,1.8,2.0 --g 0.05,0.02 --trials 16 --particles 100 --half-width 10 --seed 2026 --out $CAMP/cuda_N100_g002_g005.h5
    $HOP sweep ${common[*]} --w-over-d 0.6,0.8,0.9 --g 0.02 --trials 12 --particles 100 --half-width 10 --seed 2027 --out $CAMP/cuda_N100_narrow_exit.h5
    $HOP sweep ${common[*]} --w-over-d 1.25,1.4,1.6,1.8,2.0,2.2,2.4 --g 1e-2 --trials 150 --particles 200 --seed 2029 --out $CAMP/N200_g1e-2.h5
    $HOP sweep ${common[*]} --w-over-d 1.8,2.1,2.4,2.7,3.0 --g 1e-3 --trials 100 --particles 200 --seed 2030 --out $CAMP/N200_g1e-3.h5
  " > "$CAMP/queue1.log" 2>&1 < /dev/null &
  # 2: the paper's scene (800 particles, X = 30) at g = 1e-2: the P_clog curve and Fig. 5's w/d
  setsid nohup bash -c "
    $HOP sweep ${common[*]} --w-over-d 1.25,1.4,1.6,1.8,2.0,2.2,2.4 --g 1e-2 --trials ${PAPER_TRIALS:-150} --seed 2028 --out $CAMP/paper_g1e-2.h5
  " > "$CAMP/queue2.log" 2>&1 < /dev/null &
  sleep 2
  echo "started: $(pgrep -fc 'hopper sweep') sweeps"
  ;;
ckpt)
  # a call of its own carrying .ckpt (git-excluded): mid-trial checkpoints for campaigns5
  mkdir -p /tmp/ckpt && cp -r .ckpt/. /tmp/ckpt/ && du -sh /tmp/ckpt
  ;;
snapshot)
  nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader > "$CAMP/nvidia_smi_now.txt" 2>&1
  tail -c 3000 "$CAMP"/queue*.log 2>/dev/null | tr '\r' '\n' | tail -n 40
  # mid-trial checkpoints (~40 kB a running trial) come back while they are few; at
  # hundreds of trials they are more than a command returns and stay on the machine
  # (finished trials are in the archives and shards either way)
  ckpt_bytes=$(find "$CAMP" -name '*.ckpt' -printf '%s\n' | awk '{s += $1} END {print s + 0}')
  keep=(--exclude='*.ckpt')
  [ "$ckpt_bytes" -le "${CKPT_MAX:-30000000}" ] && keep=()
  echo "checkpoints: $ckpt_bytes bytes (${keep[*]:-all kept})"
  tar czf /tmp/session.tgz "${keep[@]}" -C /tmp camp 2>/dev/null
  split -b 15m -d -a 2 /tmp/session.tgz "$OUT/session.tgz."
  ls -l "$OUT"
  ;;
wait)
  end=$((SECONDS + ${2:-540}))
  while [ $SECONDS -lt $end ] && pgrep -f "hopper sweep" > /dev/null; do sleep 5; done
  bash "$SELF" snapshot
  ;;
*)
  sed -n 2,15p "$0"
  exit 2
  ;;
esac
