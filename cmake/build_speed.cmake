# How the tree compiles faster without changing what it computes. docs/testing.md ("Where the
# minutes go") has the measurements behind each choice, and what was tried and did not pay.
#
# Unity batches (RPGPE_UNITY_BUILD). A library's sources compile a batch at a time, each batch
# one translation unit that includes up to RPGPE_UNITY_BATCH_SIZE of them. Most of a file's
# compile is the same third-party headers (gRPC, protobuf and the generated rpgpe.v1 code,
# CLI11, whose header-only validators generate code in every file that includes it, JSON,
# abseil, Eigen): a batch parses and generates them once. Six client files take 61 s apart and
# 17 s as one batch. Files with options of their own (the numerical kernels of common/, compiled
# with -O3 / -ffp-contract=off) are never batched; the other files compute the same bits
# batched or not (IEEE arithmetic at -O2 without -ffast-math does not depend on inlining; the
# paper experiments' CSVs and the Python ports' exactness tests check it). A batch is one
# translation unit, so two files of one library must not define the same name in anonymous
# namespaces (or static): a helper both need lives in a header of its own.
# tests/thread_safety_check.py reads the batches back into their files.
#
# Tests' own code (RPGPE_TEST_DEBUG_INFO, RPGPE_TEST_OPTIMIZATION). Test files are half of
# the compile: GoogleTest's macros expand to much code that is compiled once and run once. They
# compile with -g1 (line tables: backtraces, gdb's `bt` and sanitizer reports still name file
# and line; a third less work than -g) and, in optimized builds, at -O1 (a fifth less than
# -O2). This is the tests' own code only: the libraries they test compile as the product does,
# and the assertions are the same. The sanitizer build compiles everything at its -O0 (tests/
# run.sh). Benchmarks and the load test keep the build type's optimization (they measure it)
# and get -g1. The product keeps its build type's flags (RelWithDebInfo's -g with
# deploy/build.sh); tests/run.sh builds its trees with -g1 throughout, and deploy/Dockerfile
# builds the image's binaries with -g0.
#
# Linking (RPGPE_LINKER). LLVM's lld (Debian's lld, deploy/install-deps.sh) links in half of GNU
# ld's CPU time (the e2e_tests group: 0.7 CPU-s against 1.4); without it, the compiler's default.
# The sanitizer build links its executables without PIE: each of the hundreds of processes the
# end-to-end tests start (CLI calls polled in a loop, daemons) then skips about a million
# relative relocations at start-up (a quarter of an instrumented CLI's start; nothing of what
# the sanitizers check depends on the load address).
#
# The CLI's start-up (RPGPE_STATIC_CLI). `rpgpe` starts once per command (scripts poll `rpgpe
# status`; the end-to-end tests start it thousands of times; `rpgpe submit` then `rpgpe watch`
# is what bench/e2e.py times): linked against Debian's shared gRPC, protobuf and Abseil it spends
# most of its ~18 ms start relocating about 50 libraries. It links against the static archives
# the same -dev packages ship instead (cmake/link_static_deps.sh, a link launcher that swaps them
# in all or none, so the CLI never links a static and a shared copy of one library); the
# daemons, tests and the Python module stay as they are.
#
# Precompiled headers were tried and measured and did not pay with GCC 12 (docs/testing.md):
# the PCH of these headers is 280-435 MB, and loading it costs about what parsing them does.
find_program(RPGPE_LLD ld.lld)
if(RPGPE_LLD)
  set(rpgpe_default_linker lld)
else()
  set(rpgpe_default_linker "")
endif()
set(RPGPE_LINKER "${rpgpe_default_linker}" CACHE STRING
    "Linker for -fuse-ld= (lld, mold, gold, bfd; empty: the compiler's default)")
if(RPGPE_LINKER)
  add_link_options(-fuse-ld=${RPGPE_LINKER})
endif()
if(RPGPE_SANITIZE)
  add_link_options($<$<STREQUAL:$<TARGET_PROPERTY:TYPE>,EXECUTABLE>:-no-pie>)
endif()

option(RPGPE_UNITY_BUILD "Compile the libraries in unity batches (cmake/build_speed.cmake)" ON)
set(RPGPE_UNITY_BATCH_SIZE 8 CACHE STRING "Sources per unity batch (cmake/build_speed.cmake)")
set(RPGPE_TEST_DEBUG_INFO "-g1" CACHE STRING
    "Debug-information flag of tests, test tools and benchmarks (empty: the build type's)")
set(RPGPE_TEST_OPTIMIZATION "-O1" CACHE STRING
    "Optimization of the tests' own code in Release and RelWithDebInfo builds (empty: the build type's)")

# rpgpe_unity(TARGET): TARGET's sources compile in unity batches.
function(rpgpe_unity target)
  if(RPGPE_UNITY_BUILD)
    set_target_properties(${target} PROPERTIES UNITY_BUILD ON
                          UNITY_BUILD_BATCH_SIZE ${RPGPE_UNITY_BATCH_SIZE})
  endif()
endfunction()

add_library(rpgpe_bench_flags INTERFACE)
if(RPGPE_TEST_DEBUG_INFO)
  target_compile_options(rpgpe_bench_flags INTERFACE
                         $<$<COMPILE_LANGUAGE:CXX>:${RPGPE_TEST_DEBUG_INFO}>)
endif()
add_library(rpgpe_tests_flags INTERFACE)
target_link_libraries(rpgpe_tests_flags INTERFACE rpgpe_bench_flags)
if(RPGPE_TEST_OPTIMIZATION AND NOT RPGPE_SANITIZE)
  target_compile_options(rpgpe_tests_flags INTERFACE
    "$<$<AND:$<COMPILE_LANGUAGE:CXX>,$<CONFIG:Release,RelWithDebInfo>>:${RPGPE_TEST_OPTIMIZATION}>")
endif()

# rpgpe_test_build(TARGET): TARGET is a test or a test tool.
function(rpgpe_test_build target)
  target_link_libraries(${target} PRIVATE rpgpe_tests_flags)
endfunction()

# rpgpe_bench_build(TARGET): TARGET is a benchmark or the load test.
function(rpgpe_bench_build target)
  target_link_libraries(${target} PRIVATE rpgpe_bench_flags)
endfunction()

option(RPGPE_STATIC_CLI
       "Link the CLI against the static archives of gRPC, protobuf and Abseil (cmake/build_speed.cmake)"
       ON)

# rpgpe_link_static_deps(TARGET): TARGET links gRPC, protobuf and Abseil statically (above).
function(rpgpe_link_static_deps target)
  if(RPGPE_STATIC_CLI)
    set_property(TARGET ${target} PROPERTY RULE_LAUNCH_LINK
                 "bash ${PROJECT_SOURCE_DIR}/cmake/link_static_deps.sh")
  endif()
endfunction()
