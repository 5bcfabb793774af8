#!/usr/bin/env bash
# Writes the seed corpus of the `loaders` fuzz target from the repository's own files:
# the first byte picks the loader (0 pipeline, 1 robot.toml, 2 terrain, 3 motion set).
# Usage: fuzz/seeds/make_loader_seeds.sh [DIR]   (default fuzz/corpus/loaders)
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
out="${1:-$repo/fuzz/corpus/loaders}"
mkdir -p "$out"
seed() { # <selector byte> <file> [sed expression]
    local name
    name="$(basename "$(dirname "$2")")_$(basename "$2")"
    { printf "\\x$1"; sed -e "${3:-}" "$2"; } > "$out/$1_$name"
}
for f in "$repo"/pipelines/*.toml "$repo"/pipelines/fragments/*.toml; do seed 00 "$f"; done
# The target's scratch robot lives in robots/fuzz/, beside the robots' own directories.
for f in "$repo"/robots/*/robot.toml; do
    robot="$(basename "$(dirname "$f")")"
    seed 01 "$f" "s#^urdf = \"\\([^./][^\"]*\\)\"#urdf = \"../$robot/\\1\"#"
done
for f in "$repo"/terrains/*.toml; do seed 02 "$f"; done
for f in "$repo"/motions/*.toml; do seed 03 "$f"; done
echo "$(ls "$out" | wc -l) seeds in $out"
