#!/usr/bin/env bash
# libFuzzer targets of fuzz/ (issue 6, item 1): installs the pinned cargo-fuzz into .tools if
# missing, builds every target, runs each for DEPTHPILOT_FUZZ_TIME seconds (default 60) and
# exits non-zero on a crash, naming the saved input. Works on the stable toolchain: the targets
# are built without a sanitizer (-s none; the Rust code is memory-safe, the fuzzer hunts panics
# and broken invariants). DEPTHPILOT_FUZZ_SANITIZER=address builds with AddressSanitizer, which
# needs unstable rustc flags (RUSTC_BOOTSTRAP=1 is set for that build).
#
# Environment:
#   DEPTHPILOT_FUZZ_TIME       seconds per target (default 60)
#   DEPTHPILOT_FUZZ_TARGETS    space-separated targets (default: all of fuzz/Cargo.toml)
#   DEPTHPILOT_FUZZ_SANITIZER  none (default) or address
#   DEPTHPILOT_FUZZ_SEED       libFuzzer's random seed (default 0: a new one each run; the test
#                              command fixes it so a CI run is repeatable)
#   CARGO_BUILD_JOBS           cargo's build parallelism, as for any cargo build
# Corpus: fuzz/corpus/<target> (kept between runs, git-ignored) plus the committed seeds and
# regression inputs in fuzz/seeds/<target>. Crashes: fuzz/artifacts/<target>/.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD

CARGO_FUZZ_VERSION=0.13.2
tools="$root/.tools"
cargo_fuzz="$tools/bin/cargo-fuzz"
time_s=${DEPTHPILOT_FUZZ_TIME:-60}
sanitizer=${DEPTHPILOT_FUZZ_SANITIZER:-none}
seed=${DEPTHPILOT_FUZZ_SEED:-0}

if ! [[ "$time_s" =~ ^[0-9]+$ ]] || [ "$time_s" -lt 1 ]; then
    echo "fuzz.sh: DEPTHPILOT_FUZZ_TIME must be a positive number of seconds, not '$time_s'" >&2
    exit 2
fi
if ! [[ "$seed" =~ ^[0-9]+$ ]]; then
    echo "fuzz.sh: DEPTHPILOT_FUZZ_SEED must be a non-negative integer, not '$seed'" >&2
    exit 2
fi
case "$sanitizer" in
    none) ;;
    address) export RUSTC_BOOTSTRAP=1 ;;
    *)
        echo "fuzz.sh: DEPTHPILOT_FUZZ_SANITIZER must be none or address, not '$sanitizer'" >&2
        exit 2
        ;;
esac

if ! "$cargo_fuzz" --version 2>/dev/null | grep -qx "cargo-fuzz $CARGO_FUZZ_VERSION"; then
    echo "fuzz.sh: installing cargo-fuzz $CARGO_FUZZ_VERSION into .tools"
    cargo install cargo-fuzz --version "$CARGO_FUZZ_VERSION" --locked --root "$tools" </dev/null
fi

if [ -n "${DEPTHPILOT_FUZZ_TARGETS:-}" ]; then
    read -r -a targets <<<"$DEPTHPILOT_FUZZ_TARGETS"
else
    mapfile -t targets < <("$cargo_fuzz" list --fuzz-dir fuzz </dev/null)
fi
if [ "${#targets[@]}" -eq 0 ]; then
    echo "fuzz.sh: no fuzz targets found" >&2
    exit 1
fi

echo "fuzz.sh: building ${targets[*]} (sanitizer $sanitizer)"
build_start=$SECONDS
"$cargo_fuzz" build --fuzz-dir fuzz -s "$sanitizer" </dev/null
echo "fuzz.sh: built in $((SECONDS - build_start)) s"

failed=0
summary=()
for target in "${targets[@]}"; do
    corpus="fuzz/corpus/$target"
    artifacts="fuzz/artifacts/$target"
    seeds="fuzz/seeds/$target"
    mkdir -p "$corpus" "$artifacts"
    dirs=("$corpus")
    if [ -d "$seeds" ]; then
        dirs+=("$seeds")
    fi
    log="fuzz/artifacts/$target.log"
    echo "fuzz.sh: running $target for $time_s s (log $log)"
    status=0
    # Every committed seed and regression input runs first (libFuzzer reads the corpus dirs
    # before mutating); -timeout reports a unit slower than 60 s as a hang.
    "$cargo_fuzz" run --fuzz-dir fuzz -s "$sanitizer" "$target" "${dirs[@]}" -- \
        -max_total_time="$time_s" -seed="$seed" -timeout=60 -print_final_stats=1 \
        -artifact_prefix="$artifacts/" </dev/null >"$log" 2>&1 || status=$?
    rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -n 1)
    runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)
    if [ "$status" -ne 0 ]; then
        failed=1
        artifact=$(sed -n 's/.*Test unit written to \([^ ]*\).*/\1/p' "$log" | tail -n 1)
        echo "fuzz.sh: $target FAILED (exit $status)"
        grep -m 1 -A 2 "panicked at" "$log" || tail -n 30 "$log"
        if [ -n "$artifact" ]; then
            echo "fuzz.sh: crashing input: $artifact"
            echo "fuzz.sh: reproduce: $cargo_fuzz run --fuzz-dir fuzz -s $sanitizer $target $artifact"
            echo "fuzz.sh: minimise:  $cargo_fuzz tmin --fuzz-dir fuzz -s $sanitizer $target $artifact"
        fi
        summary+=("$target: CRASH ${artifact:-(no artifact)}, ${runs:-?} runs, ${rate:-?} execs/s")
    else
        summary+=("$target: ok, ${runs:-?} runs, ${rate:-?} execs/s, corpus $(find "$corpus" -type f | wc -l) inputs")
    fi
done

echo "fuzz.sh: summary"
for line in "${summary[@]}"; do
    echo "  $line"
done
exit "$failed"
