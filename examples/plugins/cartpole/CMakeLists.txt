# The cart-pole environment plugin (cartpole.c): one shared library built
# from rpgpe/env_plugin.h alone.
#
# In the rpgpe tree it is built with everything else, to
# ${build}/plugins/cartpole.so. Outside the tree, after rpgpe's install
# (`cmake --install build --prefix /usr/local` installs the header,
# lib/cmake/rpgpe-plugin/rpgpe-pluginConfig.cmake and
# lib/pkgconfig/rpgpe-plugin.pc), this same file builds it standalone:
#
#   cmake -S examples/plugins/cartpole -B /tmp/cartpole-build \
#         -DCMAKE_PREFIX_PATH=/usr/local
#   cmake --build /tmp/cartpole-build        # -> /tmp/cartpole-build/cartpole.so
#
# A plugin of your own needs only these lines:
#
#   cmake_minimum_required(VERSION 3.16)
#   project(my_env LANGUAGES C)              # or CXX
#   find_package(rpgpe-plugin CONFIG REQUIRED)
#   add_library(my_env MODULE my_env.c)
#   target_link_libraries(my_env PRIVATE rpgpe::plugin m)
#   set_target_properties(my_env PROPERTIES PREFIX "")
#
# or, without CMake, with the pkg-config file:
#
#   cc -std=c11 -O2 -fPIC -shared $(pkg-config --cflags rpgpe-plugin) my_env.c -o my_env.so -lm
cmake_minimum_required(VERSION 3.16)
if(CMAKE_SOURCE_DIR STREQUAL CMAKE_CURRENT_SOURCE_DIR)
  project(rpgpe_cartpole_plugin LANGUAGES C)
  find_package(rpgpe-plugin CONFIG REQUIRED)
endif()

# cartpole.so (a continuous force) and cartpole_discrete.so (Gymnasium's
# Discrete(2) action space, plugin ABI version 2), from one source.
add_library(cartpole MODULE cartpole.c)
add_library(cartpole_discrete MODULE cartpole.c)
target_compile_definitions(cartpole_discrete PRIVATE RPGPE_CARTPOLE_DISCRETE)
foreach(target cartpole cartpole_discrete)
  target_link_libraries(${target} PRIVATE rpgpe::plugin m)
  # No fused multiply-adds, whatever -march says: the same bits on every
  # build, so workers built differently share the environment's fingerprint.
  target_compile_options(${target} PRIVATE -ffp-contract=off)
  set_target_properties(${target} PROPERTIES PREFIX "" C_STANDARD 11 C_EXTENSIONS OFF)
  if(DEFINED RPGPE_PLUGIN_OUTPUT_DIR)
    set_target_properties(${target} PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${RPGPE_PLUGIN_OUTPUT_DIR})
  endif()
endforeach()
