#!/usr/bin/env bash
# Builds the rpgpe image from deploy/Dockerfile, labels it with its version and revision, tags
# it, and (with --push) pushes the tags (deploy/README.md "Publishing the image").
#
#   deploy/publish-image.sh REPOSITORY [--push] [--no-latest] [-- EXTRA_BUILD_ARGS...]
#
#   REPOSITORY   e.g. ghcr.io/OWNER/rpgpe, registry.example.org/ml/rpgpe, localhost/rpgpe
#   --push       push every tag (refused when the working tree has uncommitted changes: the
#                revision label would not name what was built)
#   --no-latest  do not move REPOSITORY:latest
#   RPGPE_ENGINE docker (default when present) or podman
#
# Tags: VERSION (from CMakeLists.txt's project(VERSION), which the binaries print), MAJOR.MINOR,
# sha-<12 hex of the commit> and latest. Labels: org.opencontainers.image.version = VERSION and
# .revision = the commit (suffixed -dirty for a build of uncommitted changes). The Dockerfile
# refuses a version its binaries do not print.
set -euo pipefail
cd "$(dirname "$0")/.."

usage() {
  echo "usage: deploy/publish-image.sh REPOSITORY [--push] [--no-latest] [-- EXTRA_BUILD_ARGS...]" >&2
  exit 2
}
[ $# -ge 1 ] || usage
repository=$1
shift
[[ $repository != -* && $repository != *:* ]] ||
  { echo "publish-image: REPOSITORY is a name without a tag, e.g. ghcr.io/OWNER/rpgpe" >&2; exit 2; }
push=0
latest=1
extra=()
while [ $# -gt 0 ]; do
  case "$1" in
    --push) push=1 ;;
    --no-latest) latest=0 ;;
    --) shift; extra=("$@"); break ;;
    *) usage ;;
  esac
  shift
done

engine=${RPGPE_ENGINE:-}
if [ -z "$engine" ]; then
  if command -v docker >/dev/null; then engine=docker; else engine=podman; fi
fi
command -v "$engine" >/dev/null || { echo "publish-image: $engine is not installed" >&2; exit 1; }

version=$(sed -n 's/^project(rpgpe VERSION \([0-9][0-9.]*\).*/\1/p' CMakeLists.txt)
[[ $version =~ ^[0-9]+\.[0-9]+\.[0-9]+$ ]] ||
  { echo "publish-image: no project(rpgpe VERSION X.Y.Z) in CMakeLists.txt" >&2; exit 1; }
revision=$(git rev-parse HEAD 2>/dev/null || echo unknown)
dirty=0
if [ "$revision" != unknown ] && [ -n "$(git status --porcelain --untracked-files=no)" ]; then
  dirty=1
  revision+="-dirty"
fi
if [ $push = 1 ] && { [ $dirty = 1 ] || [ "$revision" = unknown ]; }; then
  echo "publish-image: --push needs a clean git checkout (revision $revision)" >&2
  exit 1
fi

tags=("$repository:$version" "$repository:${version%.*}")
[ "$revision" != unknown ] && tags+=("$repository:sha-${revision:0:12}")
[ $latest = 1 ] && tags+=("$repository:latest")

tag_args=()
for t in "${tags[@]}"; do tag_args+=(-t "$t"); done
echo "publish-image: building $repository $version (revision $revision) with $engine"
"$engine" build -f deploy/Dockerfile --build-arg "RPGPE_VERSION=$version" \
  --build-arg "RPGPE_REVISION=$revision" "${tag_args[@]}" ${extra[@]+"${extra[@]}"} .
printf 'publish-image: tagged %s\n' "${tags[@]}"
if [ $push = 1 ]; then
  for t in "${tags[@]}"; do "$engine" push "$t"; done
fi
