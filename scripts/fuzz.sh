#!/usr/bin/env bash
# Builds the libFuzzer targets (tests/fuzz: clang-14, ASan + UBSan, BRICKRAY_FUZZ=ON) into
# build-fuzz/ and runs each for SECONDS (default 20), then prints per target the executions,
# the coverage libFuzzer reached (cov: edges, ft: features), the corpus size and any crash.
# Exits 1 when a target crashed (its input is under build-fuzz/artifacts/TARGET/), 77 when clang
# cannot be installed here (not root). The README's test command runs it for 10 s per target
# (ctest Fuzz.EveryTargetBriefly); run it longer by hand: scripts/fuzz.sh 600.
#
#   scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]
#
# Corpora live in build-fuzz/corpus/TARGET and grow from run to run. Each run adds the seeds
# of tests/fuzz/seeds/TARGET, the seeds each target makes with brickray's own writers, and
# files from ../shared/data when it is there (headers, zarr.json, grids; never copied into the
# repository). Reproduce a crash: build-fuzz/bin/brickray_fuzz_TARGET ARTIFACT.
# Environment: BRICKRAY_FUZZ_BUILD_DIR (default build-fuzz), BRICKRAY_DATA_DIR (default
# ../shared/data), BRICKRAY_JOBS (build jobs, default nproc).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${BRICKRAY_FUZZ_BUILD_DIR:-$root/build-fuzz}"
data="${BRICKRAY_DATA_DIR:-$root/../shared/data}"
jobs="${BRICKRAY_JOBS:-$(nproc)}"
seconds="${1:-20}"
[ $# -gt 0 ] && shift
all_targets=(scene session_patch zarr_meta chunk grid headers tile_planes proto)
targets=("${@:-${all_targets[@]}}")
if ! [[ "$seconds" =~ ^[1-9][0-9]*$ ]]; then
  echo "usage: scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]   (targets: ${all_targets[*]})" >&2
  exit 2
fi

# --- toolchain: clang-14 with libFuzzer (libclang-rt-14-dev) ----------------------------------
have_clang() {
  command -v clang++-14 >/dev/null && compgen -G "/usr/lib/llvm-14/lib/clang/*/lib/linux/libclang_rt.fuzzer-x86_64.a" >/dev/null
}
if ! have_clang; then
  if [ "$(id -u)" -eq 0 ]; then
    echo "fuzz: installing clang-14 libclang-rt-14-dev"
    env DEBIAN_FRONTEND=noninteractive apt-get update -qq
    env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends clang-14 libclang-rt-14-dev
  else
    # 77: skipped (ctest's SKIP_RETURN_CODE), not failed: this machine cannot build the targets.
    echo "fuzz: SKIPPED: needs clang++-14 and libFuzzer: sudo apt-get install clang-14 libclang-rt-14-dev" >&2
    exit 77
  fi
fi

# --- build ------------------------------------------------------------------------------------
# Debug keeps assertions on (Result::value() of an error, nlohmann's JSON_ASSERT); the fuzz
# flags set -O1 after it.
echo "fuzz: configuring $build"
if ! CC=clang-14 CXX=clang++-14 cmake -S "$root" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Debug -DBRICKRAY_FUZZ=ON \
    -DBRICKRAY_BUILD_BENCHMARKS=OFF >"$build.configure.log" 2>&1; then
  cat "$build.configure.log" >&2
  echo "fuzz: configure failed (missing Debian packages? scripts/setup_deps.sh installs them)" >&2
  exit 2
fi
rm -f "$build.configure.log"
echo "fuzz: building brickray_fuzzers"
cmake --build "$build" --target brickray_fuzzers -j "$jobs"

# --- seeds from ../shared/data ------------------------------------------------------------------
# The headers target reads byte 0 as the extension (0 .nhdr, 1 .nrrd, 2 .nii, 3 .nii.gz,
# 4 .raw), then the file; large files are cut (the header is what is fuzzed).
seed_file() {  # seed_file SELECTOR OUT < content
  { printf "\\x$(printf %02x "$1")"; cat; } >"$2"
}
add_data_seeds() {  # add_data_seeds TARGET CORPUS: prints how many it added
  local target=$1 corpus=$2 n=0 f base
  if [ ! -d "$data" ]; then echo 0; return; fi
  case "$target" in
    scene | session_patch)
      for f in "$root"/scripts/scenes/*.json; do cp "$f" "$corpus/scenes_$(basename "$f")"; n=$((n + 1)); done
      while IFS= read -r -d '' f; do
        cp "$f" "$corpus/data_$(basename "$f")"; n=$((n + 1))
      done < <(find "$data" -maxdepth 3 -name '*.json' -size -64k -print0)
      ;;
    zarr_meta)
      while IFS= read -r -d '' f; do
        cp "$f" "$corpus/data_$(echo "${f#"$data"/}" | tr / _)"; n=$((n + 1))
      done < <(find "$data" -maxdepth 6 -name zarr.json -size -64k -print0)
      ;;
    grid)
      while IFS= read -r -d '' f; do
        cp "$f" "$corpus/data_$(echo "${f#"$data"/}" | tr / _)"; n=$((n + 1))
      done < <(find "$data" -maxdepth 6 -path '*/minmax/*.grid' -size -1M -print0)
      ;;
    headers)
      while IFS= read -r -d '' f; do
        base=$(basename "$f")
        case "$base" in
          # A detached header names its data files; the harness offers one, data.raw.
          *.nhdr) sed 's/^data file:.*/data file: data.raw/' "$f" | seed_file 0 "$corpus/data_$base" ;;
          *.nrrd) head -c 16384 "$f" | seed_file 1 "$corpus/data_$base" ;;
          *.nii) head -c 4096 "$f" | seed_file 2 "$corpus/data_$base" ;;
          *.nii.gz)
            gzip -dc "$f" 2>/dev/null | head -c 4096 | seed_file 2 "$corpus/data_${base%.gz}" || true
            gzip -dc "$f" 2>/dev/null | head -c 4096 | gzip -c | seed_file 3 "$corpus/data_$base" || true
            n=$((n + 1))
            ;;
          *.raw) { echo "${base%.raw}"; head -c 256 "$f"; } | seed_file 4 "$corpus/data_$base" ;;
        esac
        n=$((n + 1))
      done < <(find "$data" -maxdepth 3 \( -name '*.nhdr' -o -name '*.nrrd' -o -name '*.nii' -o -name '*.nii.gz' \
                 -o -name '*.raw' \) -print0)
      ;;
  esac
  echo "$n"
}

dict_of() {
  case "$1" in
    scene | session_patch) echo "$root/tests/fuzz/dicts/scene.dict" ;;
    zarr_meta) echo "$root/tests/fuzz/dicts/zarr.dict" ;;
    headers) echo "$root/tests/fuzz/dicts/headers.dict" ;;
  esac
}

# --- run --------------------------------------------------------------------------------------
summary=()
crashed=0
for t in "${targets[@]}"; do
  bin="$build/bin/brickray_fuzz_$t"
  if [ ! -x "$bin" ]; then echo "fuzz: no target '$t' (targets: ${all_targets[*]})" >&2; exit 2; fi
  corpus="$build/corpus/$t"
  artifacts="$build/artifacts/$t"
  log="$build/logs/$t.log"
  mkdir -p "$corpus" "$artifacts" "$(dirname "$log")"
  [ -d "$root/tests/fuzz/seeds/$t" ] && cp -n "$root/tests/fuzz/seeds/$t"/* "$corpus"/ 2>/dev/null || true
  empty=$(mktemp -d)
  BRICKRAY_FUZZ_SEED_DIR="$corpus" "$bin" -runs=0 "$empty" >/dev/null 2>&1 || true  # its generated seeds
  rmdir "$empty"
  from_data=$(add_data_seeds "$t" "$corpus")
  dict=$(dict_of "$t")
  echo "fuzz: $t for ${seconds}s ($(ls "$corpus" | wc -l) inputs, $from_data from $data)"
  # headers: teem leaks on some bad files (tests/fuzz/lsan.supp). Its leaks are matched on malloc
  # stacks through libz, which only the slow unwinder walks (kept short: it costs per frame),
  # and found once, when the process exits, instead of after every input that leaked (a full
  # leak scan each time, 8x slower): a leak of brickray's still fails the run, with its stack.
  asan_options="${ASAN_OPTIONS:-}"
  leaks=()
  if [ "$t" = headers ]; then
    asan_options="fast_unwind_on_malloc=0:malloc_context_size=10${asan_options:+:$asan_options}"
    leaks=(-detect_leaks=0)
  fi
  set +e
  ASAN_OPTIONS="$asan_options" LSAN_OPTIONS="suppressions=$root/tests/fuzz/lsan.supp${LSAN_OPTIONS:+:$LSAN_OPTIONS}" \
    "$bin" "$corpus" -max_total_time="$seconds" -rss_limit_mb=2048 -malloc_limit_mb=2048 -timeout=10 \
    -print_final_stats=1 -artifact_prefix="$artifacts/" ${dict:+-dict="$dict"} "${leaks[@]}" >"$log" 2>&1
  rc=$?
  set -e
  execs=$(grep -o 'stat::number_of_executed_units: [0-9]*' "$log" | tail -1 | awk '{print $2}' || true)
  last=$(grep -E '^#[0-9]+.*cov:' "$log" | tail -1 || true)  # libFuzzer's last status line
  cov=$(echo "$last" | grep -o 'cov: [0-9]*' | awk '{print $2}' || true)
  ft=$(echo "$last" | grep -o 'ft: [0-9]*' | awk '{print $2}' || true)
  [ -n "$execs" ] || execs=$(echo "$last" | sed -nE 's/^#([0-9]+).*/\1/p')
  files=$(ls "$corpus" | wc -l)
  size=$(du -sh --apparent-size "$corpus" | cut -f1)
  artifact=$(grep -o 'Test unit written to .*' "$log" | tail -1 | sed 's/Test unit written to //' || true)
  if [ $rc -ne 0 ] || [ -n "$artifact" ]; then
    crashed=1
    reason=$(grep -m1 -E '^==[0-9]+==ERROR|^SUMMARY|runtime error|invariant broken|ERROR: libFuzzer' "$log" | cut -c1-150 || true)
    result="CRASH ${artifact:-rc=$rc} ($reason; log $log)"
  else
    result="ok"
  fi
  summary+=("$(printf '%-14s %12s %8s %8s %7s %8s  %s' "$t" "${execs:-?}" "${cov:-?}" "${ft:-?}" "$files" "$size" "$result")")
done

echo
printf '%-14s %12s %8s %8s %7s %8s  %s\n' target executions cov ft corpus size result
printf '%s\n' "${summary[@]}"
if [ $crashed -ne 0 ]; then
  echo "fuzz: crashes found; reproduce with $build/bin/brickray_fuzz_TARGET ARTIFACT" >&2
  exit 1
fi
