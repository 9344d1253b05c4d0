#!/usr/bin/env bash
# On the GPU machine: `stash` copies the warp-lang pieces this call carried (.warpa/, .warpb/, made by
# benchmarks/warp_wheel.sh) to /tmp/warp-parts, which outlives the call while the machine stays warm;
# `install` joins them, checks the checksum and unpacks warp into /tmp/site (where device_env.sh puts brax).
set -uo pipefail
parts=/tmp/warp-parts
case "${1:-}" in
  stash)
    mkdir -p "$parts"
    for d in .warpa .warpb; do [ -d "$d" ] && cp "$d"/* "$parts"/; done
    ls -la "$parts" ;;
  install)
    [ -d /tmp/site/brax ] || { echo "device_warp: /tmp/site has no brax: not the machine of the first call" >&2; exit 1; }
    [ -f "$parts/SHA256" ] && [ -f "$parts/part.aa" ] || { echo "device_warp: pieces missing in $parts" >&2; ls "$parts" >&2; exit 1; }
    cat "$parts"/part.* > /tmp/warp.tar.xz
    echo "$(cat "$parts/SHA256")  /tmp/warp.tar.xz" | sha256sum -c - || exit 1
    tar -xJf /tmp/warp.tar.xz -C /tmp/site && echo "device_warp: warp installed in /tmp/site" ;;
  *) echo "usage: device_warp.sh stash|install" >&2; exit 2 ;;
esac
