#!/usr/bin/env bash
# Worker memory against run size, validate/stats memory, and joblib against dask, on the scenes of a full-size run.
#
#   benchmarks/av1_scale_runs.sh [WORK] [SIZES]    # WORK of benchmarks/full_size_run.sh (default /tmp/cgtp-full),
#                                                  # SIZES of the subsets (default "3000 24000")
#
# Needs WORK/raw (the scenes full_size_run.sh made or linked). For each size N of SIZES it hard-links scenes
# 1..N into WORK/subN and runs `cgtp-preprocess -j 2` on them (summary: scenes/s, peak RSS per worker), then the
# whole WORK/raw into WORK/store again; `cgtp-shards validate` and `stats` on the smallest subset's store and on
# WORK/store; then two rounds alternating joblib and `--executor dask` on the largest subset. Each run prints the
# machine's speed just before it (`machine`: CPU seconds of a fixed pure-Python loop, lower is faster), because
# a shared host's speed moves between runs. Environment: PY (default python). Remove WORK/sub* after reading.
set -euo pipefail
WORK=${1:-/tmp/cgtp-full}
SIZES=${2:-3000 24000}
PY=${PY:-python}
BIN=$(dirname "$(command -v "$PY")")
MAP=$WORK/raw/map
machine() {
  "$PY" -c "
import time
t = time.process_time(); s = 0
for i in range(5_000_000): s += i
print(f'machine {time.process_time() - t:.2f} s', end=' | ')"
}
preprocess() {  # RAW OUT [extra args]
  local raw=$1 out=$2; shift 2
  rm -rf "$out"
  /usr/bin/time -f "%e s wall, %U s user, %S s sys, max RSS %M KiB" -o "$WORK/time.txt" \
    "$BIN/cgtp-preprocess" --dataset argoverse --raw-dir "$raw" --map-dir "$MAP" --out "$out" -j 2 --no-progress \
    -q "$@" > "$WORK/summary.txt" 2>&1
  echo "$(grep -o 'throughput.*' "$WORK/summary.txt") | $(grep -o 'peak RSS.*' "$WORK/summary.txt") |" \
       "$(cat "$WORK/time.txt")"
}
echo "== $(date -u +%FT%TZ) $(lscpu | sed -n 's/^Model name: *//p'), $(nproc --all) cores"
for n in $SIZES; do
  rm -rf "$WORK/sub$n" && mkdir -p "$WORK/sub$n"
  (cd "$WORK/raw/data" && seq 1 "$n" | sed 's/$/.csv/' | xargs ln -f -t "$WORK/sub$n")
  machine; echo -n "joblib $n scenes: "; preprocess "$WORK/sub$n" "$WORK/store$n"
done
machine; echo -n "joblib all of $WORK/raw: "; preprocess "$WORK/raw/data" "$WORK/store"
read -r smallest largest <<< "$(echo "$SIZES" | tr ' ' '\n' | sort -n | sed -n '1p;$p' | xargs)"
largest=${largest:-$smallest}
for store in "$WORK/store$smallest" "$WORK/store"; do
  for cmd in validate stats; do
    /usr/bin/time -f "$cmd $store: %e s wall, %U s user, %S s sys, max RSS %M KiB" -o "$WORK/time.txt" \
      "$BIN/cgtp-shards" "$cmd" "$store" > /dev/null
    cat "$WORK/time.txt"
  done
done
for round in 1 2; do
  machine; echo -n "round $round joblib $largest scenes: "; preprocess "$WORK/sub$largest" "$WORK/store-ab"
  machine; echo -n "round $round dask $largest scenes: "; preprocess "$WORK/sub$largest" "$WORK/store-ab" --executor dask
done
rm -rf "$WORK/store-ab"
echo "== $(date -u +%FT%TZ) done"
