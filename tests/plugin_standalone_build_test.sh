#!/bin/sh
# A plugin builds outside the tree with only what rpgpe installs (the header,
# the CMake config, the pkg-config file), and the result is the same
# environment as the in-tree build (the same fingerprint).
#   plugin_standalone_build_test.sh SOURCE_DIR BUILD_DIR
set -eu
src=$1
build=$2
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cmake --install "$build" --prefix "$work/prefix" > "$work/install.log"
# Nothing of the source tree but the plugin's own directory.
cp -r "$src/examples/plugins/cartpole" "$work/cartpole"
cmake -S "$work/cartpole" -B "$work/cmake-build" -DCMAKE_PREFIX_PATH="$work/prefix" \
  > "$work/configure.log"
cmake --build "$work/cmake-build" > "$work/build.log"
pcdir=$(dirname "$(find "$work/prefix" -name rpgpe-plugin.pc)")
cc -std=c11 -O2 -ffp-contract=off -fPIC -shared \
  $(PKG_CONFIG_PATH="$pcdir" pkg-config --cflags rpgpe-plugin) \
  "$work/cartpole/cartpole.c" -o "$work/pc-cartpole.so" -lm
fingerprint() {
  # One object {"items": [offer]}: the one descriptor's fingerprint.
  "$build/bin/rpgpe" envs cartpole --local --plugin "$1" --output json |
    sed 's/.*"fingerprint":"\([^"]*\)".*/\1/'
}
in_tree=$(fingerprint "$build/plugins/cartpole.so")
with_cmake=$(fingerprint "$work/cmake-build/cartpole.so")
with_pc=$(fingerprint "$work/pc-cartpole.so")
echo "in tree: $in_tree; standalone CMake: $with_cmake; pkg-config: $with_pc"
case "$in_tree" in p1:*) ;; *) echo "no fingerprint for the in-tree plugin"; exit 1 ;; esac
[ "$in_tree" = "$with_cmake" ] && [ "$in_tree" = "$with_pc" ]
