#!/usr/bin/env bash
# libFuzzer targets of fuzz/ (issue 6, item 1): installs the pinned cargo-fuzz into .tools if
# missing, builds every target, then for each target one of
#   scripts/fuzz.sh              fuzz it for DEPTHPILOT_FUZZ_TIME seconds (default 60);
#   scripts/fuzz.sh --replay     run every committed input once and mutate nothing: the same
#                                inputs on every machine however fast, so the test command uses
#                                it (new crashes are for fuzzing to find, not for CI's luck);
#   scripts/fuzz.sh --minimise   refresh fuzz/minimised/<target>: the smallest set of the
#                                committed and local inputs that keeps all their coverage
#                                (libFuzzer -set_cover_merge), to commit after a long run.
# Exits non-zero on a crash, naming the saved input. Works on the stable toolchain: the targets
# are built without a sanitizer (-s none; the Rust code is memory-safe, the fuzzer hunts panics
# and broken invariants). DEPTHPILOT_FUZZ_SANITIZER=address builds with AddressSanitizer, which
# needs unstable rustc flags (RUSTC_BOOTSTRAP=1 is set for that build).
#
# Environment:
#   DEPTHPILOT_FUZZ_TIME       seconds of fuzzing per target (default 60)
#   DEPTHPILOT_FUZZ_TARGETS    space-separated targets (default: all of fuzz/Cargo.toml)
#   DEPTHPILOT_FUZZ_SANITIZER  none (default) or address
#   DEPTHPILOT_FUZZ_SEED       libFuzzer's random seed (default 0: a new one each run)
#   CARGO_BUILD_JOBS           cargo's build parallelism, as for any cargo build
# Inputs: fuzz/seeds/<target> (hand-made seeds and regression-* inputs of fixed bugs),
# fuzz/minimised/<target> (committed), fuzz/corpus/<target> (local, kept between runs,
# git-ignored). Crashes: fuzz/artifacts/<target>/.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD

CARGO_FUZZ_VERSION=0.13.2
tools="$root/.tools"
cargo_fuzz="$tools/bin/cargo-fuzz"
mode=fuzz
case "${1:-}" in
    "") ;;
    --replay) mode=replay ;;
    --minimise) mode=minimise ;;
    *)
        echo "fuzz.sh: unknown argument '$1' (--replay, --minimise or none)" >&2
        exit 2
        ;;
esac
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
    log="fuzz/artifacts/$target.log"
    mkdir -p "$corpus" "$artifacts"
    committed=()
    for dir in "fuzz/seeds/$target" "fuzz/minimised/$target"; do
        if [ -d "$dir" ]; then
            committed+=("$dir")
        fi
    done
    case "$mode" in
        replay)
            if [ "${#committed[@]}" -eq 0 ]; then
                echo "fuzz.sh: $target has no committed inputs to replay" >&2
                exit 1
            fi
            # libFuzzer runs every input of the directories it is given, then -runs=0 stops
            # it before the first mutation.
            dirs=("${committed[@]}")
            flags=(-runs=0)
            echo "fuzz.sh: replaying $(find "${committed[@]}" -type f | wc -l) committed inputs of $target (log $log)"
            ;;
        minimise)
            # The first directory receives the merged set; it must start empty.
            fresh=$(mktemp -d)
            dirs=("$fresh" "${committed[@]}" "$corpus")
            flags=(-set_cover_merge=1)
            echo "fuzz.sh: minimising the inputs of $target (log $log)"
            ;;
        fuzz)
            # The local corpus receives new inputs; the committed ones run first.
            dirs=("$corpus" "${committed[@]}")
            flags=(-max_total_time="$time_s" -seed="$seed")
            echo "fuzz.sh: running $target for $time_s s (log $log)"
            ;;
    esac
    status=0
    # -timeout reports a unit slower than 60 s as a hang.
    "$cargo_fuzz" run --fuzz-dir fuzz -s "$sanitizer" "$target" "${dirs[@]}" -- \
        "${flags[@]}" -timeout=60 -print_final_stats=1 \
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
            echo "fuzz.sh: shrink it: $cargo_fuzz tmin --fuzz-dir fuzz -s $sanitizer $target $artifact"
        fi
        summary+=("$target: CRASH ${artifact:-(no artifact)}, ${runs:-?} runs, ${rate:-?} execs/s")
    elif [ "$mode" = replay ]; then
        summary+=("$target: ok, ${runs:-?} committed inputs replayed, ${rate:-?} execs/s")
    elif [ "$mode" = minimise ]; then
        # Keep the hand-made seeds where they are; the minimised set replaces the old one.
        minimised="fuzz/minimised/$target"
        for seed_file in "fuzz/seeds/$target"/*; do
            [ -f "$seed_file" ] && rm -f "$fresh/$(sha1sum "$seed_file" | cut -d' ' -f1)"
        done
        rm -rf "$minimised"
        mkdir -p "$(dirname "$minimised")"
        mv "$fresh" "$minimised"
        chmod 755 "$minimised"
        summary+=("$target: $(find "$minimised" -type f | wc -l) inputs in $minimised")
    else
        summary+=("$target: ok, ${runs:-?} runs, ${rate:-?} execs/s, corpus $(find "$corpus" -type f | wc -l) inputs")
    fi
done

echo "fuzz.sh: summary"
for line in "${summary[@]}"; do
    echo "  $line"
done
exit "$failed"
