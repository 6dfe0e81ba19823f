#!/usr/bin/env bash
# Warp wheel for the GPU machine in parts of PART_MIB MiB (default 25: .warp1 ... .warp6,
# git-excluded)
# plus .warp0/install.sh, which the work call carries: it reassembles the wheel from
# /tmp/warp-parts, checks its sha256 and installs it to /tmp/warp-site.
# Why small parts: a command carries <= 64 MiB including the tracked tree (33 MiB on
# 2026-12-20, with the archives), so the shared script's 60 MiB parts do not fit, and
# 30 MiB ones left under 1 MiB to spare (docs/gpu.md).
set -euo pipefail
version=${1:-1.19.0}
root=$(git rev-parse --show-toplevel); cd "$root"
tmp=$(mktemp -d)
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
  --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 \
  --platform manylinux2014_x86_64 -d "$tmp" "warp-lang==$version"
whl=$(ls "$tmp"/warp_lang-*.whl); name=$(basename "$whl")
sum=$(sha256sum "$whl" | cut -d' ' -f1)
split -b "${PART_MIB:-25}m" -d -a 1 "$whl" "$tmp/part."
nparts=$(ls "$tmp"/part.* | wc -l)
for i in $(seq 0 $((nparts - 1))); do
  d=.warp$((i + 1))
  grep -qxF "/$d/" .git/info/exclude 2>/dev/null || echo "/$d/" >> .git/info/exclude
  rm -rf "$d"; mkdir -p "$d"; mv "$tmp/part.$i" "$d/"
  printf 'mkdir -p /tmp/warp-parts && cp %s/part.* /tmp/warp-parts/ && ls -l /tmp/warp-parts\n' "$d" > "$d/stash.sh"
done
grep -qxF "/.warp0/" .git/info/exclude || echo "/.warp0/" >> .git/info/exclude
rm -rf .warp0; mkdir -p .warp0
parts=$(for i in $(seq 0 $((nparts - 1))); do printf '/tmp/warp-parts/part.%s ' "$i"; done)
cat > .warp0/install.sh <<INSTALL
set -e
cat $parts > /tmp/$name
echo "$sum  /tmp/$name" | sha256sum -c -
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/warp-site /tmp/$name
echo 'export PYTHONPATH=/tmp/warp-site:\${PYTHONPATH:-}' > /tmp/warp-env.sh
. /tmp/warp-env.sh
python3 -c 'import warp as wp; wp.init(); print("warp", wp.__version__, wp.get_cuda_devices())'
INSTALL
rm -rf "$tmp"
for d in .warp[1-9]; do [ "${d#.warp}" -le "$nparts" ] || rm -rf "$d"; done  # parts of an earlier split
du -sh .warp? ; echo "ready: $name ($sum), $nparts parts"
