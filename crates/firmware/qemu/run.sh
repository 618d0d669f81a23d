#!/usr/bin/env bash
# Builds the Cortex-M4 harness, runs the scenario checks under QEMU (mps2-an386, -icount
# shift=0) and prints instructions per control tick, code size and RAM; then builds the boot
# chain (bootloader, app_v1, app_v2 of bootchain/) and runs its scenario with the host harness
# (harness/: cold boot, broadcast update, power cuts, bad image, watchdog; docs/bootchain.md).
# Exit status: 0 = all checks passed (or SKIPPED), non-zero = a check failed or the build broke.
set -uo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
cd "$here"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR_QEMU:-${CARGO_TARGET_DIR:-$here/target}}"
if ! command -v qemu-system-arm >/dev/null 2>&1; then
    echo "SKIPPED firmware QEMU harness: qemu-system-arm not installed (apt-get install -y qemu-system-arm)"
    exit 0
fi
if ! rustup target list --installed 2>/dev/null | grep -qx thumbv7em-none-eabihf; then
    echo "SKIPPED firmware QEMU harness: target thumbv7em-none-eabihf not installed (rustup target add thumbv7em-none-eabihf)"
    exit 0
fi
cargo build --release --bins || { echo "firmware QEMU harness: build failed"; exit 2; }
bin="$CARGO_TARGET_DIR/thumbv7em-none-eabihf/release"
# The runner line of .cargo/config.toml, with a time limit: a hung guest is a failure.
timeout 300 qemu-system-arm -cpu cortex-m4 -machine mps2-an386 -nographic -monitor none -serial none \
    -semihosting-config enable=on,target=native -icount shift=0 -kernel "$bin/scenarios"
rc=$?
if [ $rc -ne 0 ]; then
    echo "firmware QEMU harness: scenario checks FAILED (exit $rc)"
    exit 1
fi
size_tool="$(command -v arm-none-eabi-size || command -v llvm-size || true)"
if [ -n "$size_tool" ]; then
    echo "application footprint (app_size binary: every Positioner entry point, stub board):"
    "$size_tool" -A "$bin/app_size" | awk '
        $1==".vector_table"||$1==".text"||$1==".rodata" {flash+=$2}
        $1==".data" {flash+=$2; ram+=$2}
        $1==".bss"||$1==".uninit" {ram+=$2}
        END {printf "  flash %d bytes (%.1f KB, goal <= 48 KB); static RAM %d bytes (+ stack, see above)\n", flash, flash/1024, ram}'
else
    echo "application footprint: no arm-none-eabi-size (apt-get install -y binutils-arm-none-eabi)"
fi

# The boot chain: the real bootloader and two application builds, driven by the host harness.
objcopy="$(command -v arm-none-eabi-objcopy || command -v llvm-objcopy || command -v rust-objcopy || true)"
if [ -z "$objcopy" ]; then
    echo "SKIPPED boot chain on QEMU: no objcopy (apt-get install -y binutils-arm-none-eabi)"
    exit 0
fi
echo "boot chain on QEMU (bootloader + app_v1/app_v2, mock CAN, file-backed flash):"
cargo build --profile bootchain -p tessera-bootchain-qemu --bins || { echo "boot chain: build failed"; exit 2; }
host="$(rustc -vV | sed -n 's/^host: //p')"
cargo build --profile harness -p tessera-bootchain-harness --target "$host" || { echo "boot chain harness: build failed"; exit 2; }
chain="$CARGO_TARGET_DIR/bootchain-run"
mkdir -p "$chain/bins"
for b in boot app_v1 app_v2; do
    "$objcopy" -O binary "$CARGO_TARGET_DIR/thumbv7em-none-eabihf/bootchain/$b" "$chain/bins/$b.bin" \
        || { echo "boot chain: objcopy of $b failed"; exit 2; }
done
timeout 240 "$CARGO_TARGET_DIR/$host/harness/tessera-bootchain-harness" \
    --bins "$chain/bins" --work "$chain/work" --qemu "$(command -v qemu-system-arm)"
rc=$?
if [ $rc -ne 0 ]; then
    echo "boot chain on QEMU: FAILED (exit $rc)"
    exit 1
fi
