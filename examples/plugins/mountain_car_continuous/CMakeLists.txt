# MountainCarContinuous-v0 as a plugin (mountain_car_continuous.c): the example
# of a descriptor that declares its action bounds (plugin ABI version 2). Built
# in the tree to ${build}/plugins/mountain_car_continuous.so; outside it as
# examples/plugins/cartpole/CMakeLists.txt says.
cmake_minimum_required(VERSION 3.16)
if(CMAKE_SOURCE_DIR STREQUAL CMAKE_CURRENT_SOURCE_DIR)
  project(rpgpe_mountain_car_continuous_plugin LANGUAGES C)
  find_package(rpgpe-plugin CONFIG REQUIRED)
endif()

add_library(mountain_car_continuous MODULE mountain_car_continuous.c)
target_link_libraries(mountain_car_continuous PRIVATE rpgpe::plugin m)
# No fused multiply-adds: the same bits as the SDK's stand-in on every build.
target_compile_options(mountain_car_continuous PRIVATE -ffp-contract=off)
set_target_properties(mountain_car_continuous PROPERTIES PREFIX "" C_STANDARD 11
                      C_EXTENSIONS OFF)
if(DEFINED RPGPE_PLUGIN_OUTPUT_DIR)
  set_target_properties(mountain_car_continuous PROPERTIES
                        LIBRARY_OUTPUT_DIRECTORY ${RPGPE_PLUGIN_OUTPUT_DIR})
endif()
