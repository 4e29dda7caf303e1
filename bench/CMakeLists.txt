# Benchmarks (Google Benchmark) and load tests; results are reported in
# EXPERIMENTS.md's performance section with the commands that produce them. The load test is
# also a ctest entry (loadtest_smoke), so it is built with the tests; the two benchmarks only
# with RPGPE_BUILD_BENCHMARKS (the sanitizer pass of tests/run.sh builds without them: nothing
# there runs them).
if(RPGPE_BUILD_BENCHMARKS AND benchmark_FOUND)
  add_executable(rpgpe-bench estimator_bench.cc)
  target_link_libraries(rpgpe-bench PRIVATE rpgpe_common rpgpe_convert benchmark::benchmark)
  set_target_properties(rpgpe-bench PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
  rpgpe_bench_build(rpgpe-bench)
endif()

# Load test: the real coordinator with many simulated workers and jobs
# (bench/load_test.cc: the run and its report; load_fleet: the simulated workers; load_prober:
# the status calls; load_latency: percentiles and the timing breakdown; load_process_stats:
# the coordinator's memory and CPU). build/bin/rpgpe-loadtest --help lists the flags.
add_executable(rpgpe-loadtest load_test.cc load_fleet.cc load_prober.cc load_latency.cc
               load_process_stats.cc)
target_include_directories(rpgpe-loadtest PRIVATE ${CLI11_INCLUDE_DIR})
target_link_libraries(rpgpe-loadtest PRIVATE rpgpe_worker_lib rpgpe_common rpgpe_convert rpgpe_test_support
                      nlohmann_json::nlohmann_json)
set_target_properties(rpgpe-loadtest PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
add_dependencies(rpgpe-loadtest rpgpe-coordinator)
rpgpe_bench_build(rpgpe-loadtest)
add_test(NAME loadtest_smoke COMMAND rpgpe-loadtest --workers 50 --jobs 10 --max-seconds 90)
set_tests_properties(loadtest_smoke PROPERTIES LABELS bench TIMEOUT 120)

# The numerical engine per iteration, as ratios to a memory pass and to the
# noise generation (bench/engine_bench.cc; EXPERIMENTS.md "Numerical engine").
if(RPGPE_BUILD_BENCHMARKS)
  add_executable(rpgpe-engine-bench engine_bench.cc)
  target_link_libraries(rpgpe-engine-bench PRIVATE rpgpe_common)
  set_target_properties(rpgpe-engine-bench PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
  rpgpe_bench_build(rpgpe-engine-bench)
endif()
