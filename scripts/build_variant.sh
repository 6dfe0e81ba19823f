#!/usr/bin/env bash
# Build a wheel of a commit, optionally with one edit, and compile its CUDA kernels
# into .wcache, for an A/B on the GPU machine in one sitting (docs/gpu.md):
#
#   bash scripts/build_variant.sh NAME REV [FILE SED_EXPRESSION]...
#   bash scripts/build_variant.sh NAME REV PATCH.patch [FILE SED_EXPRESSION]...
#        (a variant kept as a patch in scripts/variants/, optionally with edits on top;
#        each FILE SED_EXPRESSION pair must change its file)
#   e.g. bash scripts/build_variant.sh lb4 HEAD kernels/solve.py \
#          's/^STAGE_LAUNCH_BOUNDS = None/STAGE_LAUNCH_BOUNDS = (256, 4)/'
#        bash scripts/build_variant.sh pre 47311e7
#
# writes .whlv/NAME/hopper-*.whl (git-excluded); on the GPU machine
# `bash scripts/gpu_session.sh variant .whlv/NAME` benchmarks it.  PYTHON (default
# python3) must have warp-lang.
set -euo pipefail
name=$1 rev=$2 patch=-
arg3=${3:-}
if [ "$arg3" != "${arg3%.patch}" ]; then patch=$3; shift; fi
py=${PYTHON:-python3}
root=$(git rev-parse --show-toplevel)
cd "$root"
tree="$(mktemp -d)/tree"
git worktree add -q --detach "$tree" "$rev"
trap 'git worktree remove --force "$tree"' EXIT
[ "$patch" != "-" ] && git -C "$tree" apply "$root/$patch"
shift 2
edited=
while [ $# -ge 2 ]; do
  before=$(sha256sum "$tree/$1")
  sed -i "$2" "$tree/$1"
  if [ "$before" = "$(sha256sum "$tree/$1")" ]; then
    echo "build_variant: '$2' changed nothing in $1" >&2
    exit 2
  fi
  edited="$edited${edited:+, }$1"
  shift 2
done
rm -rf ".whlv/$name"
"$py" -m pip wheel -q --no-deps -w ".whlv/$name" "$tree"
site=$(mktemp -d)
"$py" -m pip install -q --no-deps --target "$site" ".whlv/$name"/*.whl
(cd /tmp && PYTHONPATH="$site" WARP_CACHE_PATH="$root/.wcache" "$py" "$root/scripts/aot_cuda.py" > /dev/null)
echo ".whlv/$name ($(git -C "$tree" rev-parse --short HEAD)$([ "$patch" != "-" ] && echo " + $patch")${edited:+, $edited edited})"
