#!/bin/sh
# Counts the packed double multiplies (`mulpd`) in `Bank::step` of a release
# build: the innovation rows' dot product runs in SSE2 only while the block
# around it has no branch (docs/performance.md, "The step"). 25 at the time
# of writing; a count that falls means the compiler went scalar there.
# Needs objdump (binutils). Usage: tests/step-vectorised.sh [TARGET_DIR]
set -eu
cd "$(dirname "$0")/.."
target="${1:-target}"
cargo build --release -q -p fleetdiag-fdi --example step_profile --target-dir "$target"
binary="$target/release/examples/step_profile"
symbol='fleetdiag_fdi::bank::step::<impl fleetdiag_fdi::bank::Bank>::step'
objdump -d -C --no-show-raw-insn "$binary" |
    awk -v symbol="<$symbol>:" '
        index($0, symbol) { found = 1; inside = 1; next }
        inside && /^$/ { inside = 0 }
        inside && /mulpd/ { count++ }
        END {
            if (!found) { print "Bank::step not found in the binary" > "/dev/stderr"; exit 1 }
            printf "mulpd in Bank::step: %d\n", count
        }
    '
