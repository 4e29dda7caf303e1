cmake_minimum_required(VERSION 3.22)
project(rpgpe VERSION 0.1.0 LANGUAGES C CXX)

# rpgpe: a distributed rollout service for variance-regularized policy
# gradients (Zhao et al., ACML 2015). Layout:
#   common/      numerical core (estimators, trainer, environments); no gRPC.
#   service/     the job service's model: Job, WorkerInfo, the JobService interface.
#   proto/       rpgpe.v1 protocol and protobuf <-> domain conversion.
#   transport/   TLS, tokens, the coordinator's address and their flags.
#   daemon/      a daemon's start-up, signals, machine limits, metrics.
#   server/      coordinator: job manager, dispatcher, worker registry, job store.
#   worker/      stateless rollout worker.
#   experiments/ the paper's experiments and the head-to-head, their figures.
#   client/      the `rpgpe` command line.
#   python/      the Python SDK (package rpgpe).
#   tests/       unit and end-to-end tests (ctest lists every binary).

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

option(RPGPE_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(RPGPE_WERROR "Treat warnings in our own code as errors" OFF)
# OFF: only the product (the three binaries and the plugin header); no GoogleTest needed.
# deploy/Dockerfile builds this way.
option(RPGPE_BUILD_TESTS "Build the tests and benchmarks (needs GoogleTest)" ON)
# The Google Benchmark binaries of bench/ (with RPGPE_BUILD_TESTS; the load test is a test).
option(RPGPE_BUILD_BENCHMARKS "Build bench/'s benchmarks (needs Google Benchmark)" ON)

add_compile_options(-Wall -Wextra)
if(RPGPE_WERROR)
  add_compile_options(-Werror)
endif()
if(RPGPE_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer
                      -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
  # Tests that size their work to wall-clock budgets scale it down (tests/support/process.h).
  add_compile_definitions(RPGPE_SANITIZED=1)
endif()

find_package(PkgConfig REQUIRED)
find_package(Threads REQUIRED)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(absl REQUIRED)
if(RPGPE_BUILD_TESTS)
  find_package(GTest REQUIRED)
endif()
find_package(Protobuf REQUIRED)
find_package(SQLite3 REQUIRED)
find_package(spdlog REQUIRED)
find_package(nlohmann_json REQUIRED)
find_package(PNG REQUIRED)
find_package(benchmark QUIET)
# Debian's gRPC ships no reliable CMake package config: use pkg-config.
pkg_check_modules(GRPCPP REQUIRED IMPORTED_TARGET grpc++)
# The daemons' /metrics listener (daemon/metrics_http.cc): Debian's libcpp-httplib-dev.
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)
find_program(GRPC_CPP_PLUGIN grpc_cpp_plugin REQUIRED)
find_library(GRPCPP_REFLECTION grpc++_reflection REQUIRED)
find_path(CLI11_INCLUDE_DIR CLI/CLI.hpp REQUIRED)

enable_testing()

# Unity batches for the libraries, the tests' debug information and precompiled headers
# (cmake/build_speed.cmake).
include(cmake/build_speed.cmake)

add_subdirectory(common)
add_subdirectory(service)
add_subdirectory(proto)
add_subdirectory(transport)
add_subdirectory(daemon)
add_subdirectory(server)
add_subdirectory(worker)
add_subdirectory(experiments)
add_subdirectory(client)
# Environment plugins (common/include/rpgpe/env_plugin.h): the example, built
# to ${build}/plugins like the tests' own plugins.
set(RPGPE_PLUGIN_OUTPUT_DIR ${PROJECT_BINARY_DIR}/plugins)
add_subdirectory(examples/plugins/cartpole)
add_subdirectory(examples/plugins/mountain_car_continuous)
add_subdirectory(python)  # the Python SDK: venv, package, pytest suite
if(RPGPE_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(RPGPE_BUILD_TESTS)
  add_subdirectory(bench)
endif()

# What a plugin outside the tree builds against: the header, a CMake config
# (find_package(rpgpe-plugin CONFIG) -> rpgpe::plugin) and a pkg-config file.
include(GNUInstallDirs)
install(FILES common/include/rpgpe/env_plugin.h DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/rpgpe)
# Both find the prefix from where they are installed (relocatable).
file(RELATIVE_PATH RPGPE_CONFIG_PREFIX_FROM_DIR /prefix/${CMAKE_INSTALL_LIBDIR}/cmake/rpgpe-plugin
     /prefix)
configure_file(cmake/rpgpe-pluginConfig.cmake.in ${PROJECT_BINARY_DIR}/rpgpe-pluginConfig.cmake
               @ONLY)
install(FILES ${PROJECT_BINARY_DIR}/rpgpe-pluginConfig.cmake
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/rpgpe-plugin)
file(RELATIVE_PATH RPGPE_PC_PREFIX_FROM_PCDIR /prefix/${CMAKE_INSTALL_LIBDIR}/pkgconfig /prefix)
configure_file(cmake/rpgpe-plugin.pc.in ${PROJECT_BINARY_DIR}/rpgpe-plugin.pc @ONLY)
install(FILES ${PROJECT_BINARY_DIR}/rpgpe-plugin.pc DESTINATION ${CMAKE_INSTALL_LIBDIR}/pkgconfig)
