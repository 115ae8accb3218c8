#!/usr/bin/env bash
# Times two perf_report binaries alternately on one scene: A, B, A, B, ... so that the load of a
# shared machine hits both alike. Each run writes its table to OUTDIR/{a,b}-K.md.
#
#   tools/perf_alternate.sh OLD_BINARY NEW_BINARY [ROUNDS] [SCENE] [FRAMES] [OUTDIR]
#
# Both binaries must accept `--scene`, `--no-ratios` and `--out` (perf_report does). Run it from
# the crate root (the binaries read `assets/` of the crate they were built in).
set -euo pipefail
a=${1:?old binary}
b=${2:?new binary}
rounds=${3:-3}
scene=${4:-twelve_layers.ron}
frames=${5:-10}
out=${6:-target/perf_alternate}
mkdir -p "$out"
for k in $(seq 1 "$rounds"); do
    for side in a b; do
        bin=$a
        [ "$side" = b ] && bin=$b
        "$bin" --scene "$scene" --frames "$frames" --no-ratios --out "$out/$side-$k.md" >/dev/null 2>&1
        grep "^| $scene" "$out/$side-$k.md" | sed "s/^/$side $k /"
    done
done
