#!/usr/bin/env bash
# The GPU benchmark (`examples/bench_backends.rs`) on a lent device machine (an H100 or H200),
# prepared here and run there in one short call. The device machine has no Rust toolchain, no
# package registry and no `../shared`, so everything it needs travels in `.device/` (ignored by
# git, named in the call's `carry`):
#
#   tools/device_bench.sh prepare        # here: build, fetch the Vulkan loader, copy the level
#   # then the device tool's `run` with carry [".device"] and the command
#   #   tools/device_bench.sh run
#   # which writes bench_backends.txt (and the machine's nvidia-smi and vulkan facts) to $OUT.
#
# `run` also works here (on lavapipe, where libvulkan is already installed) to check the kit
# before device time is spent on it. LEVEL (its whole folder travels, for a .gltf's buffers)
# and LIGHTS (a --lights file, or "none") override the level, by default zdm2 and its rig;
# SAMPLES (default "1 4 16") lists the samples-per-texel settings baked, one bench_backends run
# each (both backends on the same samples: shadow rays per second and their ratio).
set -euo pipefail
cd "$(dirname "$0")/.."
KIT=.device

prepare() {
    # zdm2 with its rig by default; a level named by LEVEL has no lights file unless LIGHTS says.
    local level=${LEVEL:-../shared/scenes/zdm2/zdm2.glb} lights
    if [ -n "${LEVEL:-}" ]; then
        lights=${LIGHTS:-none}
    else
        lights=${LIGHTS:-../shared/scenes/zdm2/zdm2_lights.json}
    fi
    cargo build --release --example bench_backends
    rm -rf "$KIT"
    mkdir -p "$KIT/debs" "$KIT/level"
    cp target/release/examples/bench_backends "$KIT/"
    cp -r "$(dirname "$level")"/. "$KIT/level/"
    basename "$level" > "$KIT/level.name"
    if [ "$lights" != none ]; then cp "$lights" "$KIT/lights.json"; fi
    # The Vulkan loader as a package to unpack there (the device image has the NVIDIA driver
    # and its ICD but may lack libvulkan.so.1), fetched for amd64 whatever this machine is.
    local lists=/tmp/lumel-device-apt
    mkdir -p "$lists/partial"
    local o=(-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 "-oDir::State::Lists=$lists")
    apt-get "${o[@]}" update -qq
    (cd "$KIT/debs" && apt-get "${o[@]}" download libvulkan1)
    du -sh "$KIT"
}

run() {
    local out=${OUT:-out/device}
    mkdir -p "$out"
    [ -x "$KIT/bench_backends" ] || {
        echo "device_bench: no $KIT/bench_backends: run 'tools/device_bench.sh prepare' first" >&2
        exit 2
    }
    # The loader only where the machine has none (never over a system's own). grep reads all
    # of ldconfig's list (no -q): an early exit would fail the pipe under pipefail.
    if ! ldconfig -p | grep 'libvulkan\.so\.1' > /dev/null; then
        for f in "$KIT"/debs/*.deb; do dpkg -x "$f" /; done
        ldconfig
    fi
    local icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
    if [ -z "${VK_DRIVER_FILES:-}" ] && [ -f "$icd" ]; then
        export VK_DRIVER_FILES=$icd
    fi
    {
        date -u
        if command -v nvidia-smi > /dev/null; then nvidia-smi -L; else echo "no nvidia-smi"; fi
        echo "VK_DRIVER_FILES=${VK_DRIVER_FILES:-}"
        nproc
    } > "$out/machine.txt"
    local level lights=()
    level="$KIT/level/$(cat "$KIT/level.name")"
    [ ! -f "$KIT/lights.json" ] || lights=(--lights "$KIT/lights.json")
    : > "$out/bench_backends.txt"
    # Every setting runs even if one fails (device time is scarce); the exit status says so.
    local status=0
    for s in ${SAMPLES:-1 4 16}; do
        echo "## $level ${lights[*]} --samples $s" | tee -a "$out/bench_backends.txt"
        if ! "$KIT/bench_backends" "$level" "${lights[@]}" --samples "$s" 2>&1 |
            tee -a "$out/bench_backends.txt"; then
            echo "bench_backends failed at --samples $s" | tee -a "$out/bench_backends.txt"
            status=1
        fi
    done
    return $status
}

case "${1:-}" in
    prepare) prepare ;;
    run) run ;;
    *)
        echo "usage: tools/device_bench.sh prepare|run" >&2
        exit 2
        ;;
esac
