# Every test binary is registered with ctest (ctest -N lists them).
include(GoogleTest)

# rpgpe_test(NAME SOURCES... LIBS ...): one gtest binary, one ctest entry.
function(rpgpe_test name)
  cmake_parse_arguments(ARG "" "TIMEOUT" "SOURCES;LIBS;LABELS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} GTest::gtest GTest::gmock GTest::gtest_main)
  rpgpe_test_build(${name})
  add_test(NAME ${name} COMMAND ${name})
  if(NOT ARG_TIMEOUT)
    set(ARG_TIMEOUT 300)
  endif()
  # A GTEST_SKIP marks the entry skipped (not passed), which tests/run.sh refuses as root.
  set_tests_properties(${name} PROPERTIES TIMEOUT ${ARG_TIMEOUT}
                       ENVIRONMENT "RPGPE_BUILD_DIR=${PROJECT_BINARY_DIR};RPGPE_SOURCE_DIR=${PROJECT_SOURCE_DIR}"
                       SKIP_REGULAR_EXPRESSION "\\[  SKIPPED \\]")
  if(ARG_LABELS)
    set_tests_properties(${name} PROPERTIES LABELS "${ARG_LABELS}")
  endif()
endfunction()

# --- wire format: every protobuf <-> domain mapping round-trips ---
rpgpe_test(convert_test SOURCES convert_test.cc LIBS rpgpe_convert)

# --- numerical core (common/) ---
rpgpe_test(job_store_test SOURCES job_store_test.cc LIBS rpgpe_job_store rpgpe_convert SQLite::SQLite3 absl::strings)

rpgpe_test(trainer_test SOURCES trainer_test.cc LIBS rpgpe_common)
rpgpe_test(environment_test SOURCES environment_test.cc LIBS rpgpe_common)
rpgpe_test(statistics_test SOURCES statistics_test.cc LIBS rpgpe_common)

# --- end to end: the real binaries on loopback (tests/support starts them) ---
add_library(rpgpe_test_support support/history.cc support/process.cc support/rpc.cc support/session.cc)
target_include_directories(rpgpe_test_support PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_test_support PUBLIC rpgpe_proto nlohmann_json::nlohmann_json GTest::gtest)
rpgpe_test_build(rpgpe_test_support)

# A worker that misbehaves on purpose (support/faulty_worker.cc), for the
# reliability and chaos tests; built beside the real binaries.
add_executable(rpgpe-faulty-worker support/faulty_worker.cc)
target_link_libraries(rpgpe-faulty-worker PRIVATE rpgpe_test_support rpgpe_worker_lib)
rpgpe_test_build(rpgpe-faulty-worker)
target_include_directories(rpgpe-faulty-worker PRIVATE ${CLI11_INCLUDE_DIR})
set_target_properties(rpgpe-faulty-worker PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)

# Exact bits of the numerical core for the Python SDK's exactness tests
# (tests/python/test_numerics.py); built beside the real binaries.
add_executable(rpgpe-dump-numerics support/dump_numerics.cc)
target_link_libraries(rpgpe-dump-numerics PRIVATE rpgpe_common nlohmann_json::nlohmann_json)
rpgpe_test_build(rpgpe-dump-numerics)
target_include_directories(rpgpe-dump-numerics PRIVATE ${PROJECT_SOURCE_DIR})
set_target_properties(rpgpe-dump-numerics PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)

function(rpgpe_e2e_test name)
  rpgpe_test(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE rpgpe_test_support nlohmann_json::nlohmann_json)
  add_dependencies(${name} rpgpe rpgpe-coordinator rpgpe-worker rpgpe-faulty-worker)
  set_tests_properties(${name} PROPERTIES LABELS e2e)
endfunction()

rpgpe_e2e_test(distributed_test SOURCES distributed_test.cc TIMEOUT 600)
# CLI conventions (docs/cli.md): global flags, help, versions, exit codes, refused connections.
rpgpe_e2e_test(cli_conventions_test SOURCES cli_conventions_test.cc TIMEOUT 300)
# rpgpe delete / resume / fork and job ids across coordinators, on the real binaries.
rpgpe_e2e_test(job_commands_test SOURCES job_commands_test.cc TIMEOUT 600)
rpgpe_e2e_test(bad_input_test SOURCES bad_input_test.cc)
# Limits, one owner per store, bad workers, sizes, cancellation (docs/reliability.md); the
# idle-minute keepalive test is its own entry so that it overlaps with the others.
rpgpe_e2e_test(reliability_test SOURCES reliability_test.cc TIMEOUT 600)
set_tests_properties(reliability_test PROPERTIES
                     ENVIRONMENT "RPGPE_BUILD_DIR=${PROJECT_BINARY_DIR};RPGPE_SOURCE_DIR=${PROJECT_SOURCE_DIR};GTEST_FILTER=-Keepalive.*")
add_test(NAME reliability_keepalive_test COMMAND reliability_test --gtest_filter=Keepalive.*)
set_tests_properties(reliability_keepalive_test PROPERTIES TIMEOUT 300 LABELS e2e
                     ENVIRONMENT "RPGPE_BUILD_DIR=${PROJECT_BINARY_DIR};RPGPE_SOURCE_DIR=${PROJECT_SOURCE_DIR}")
rpgpe_test(thread_pool_test SOURCES thread_pool_test.cc LIBS rpgpe_common)
rpgpe_test(lq_test SOURCES lq_test.cc LIBS rpgpe_common)
rpgpe_test(mountain_car_test SOURCES mountain_car_test.cc LIBS rpgpe_common)
rpgpe_test(policy_test SOURCES policy_test.cc LIBS rpgpe_common)
rpgpe_test(rollout_test SOURCES rollout_test.cc LIBS rpgpe_common)

# --- command line (client/) ---
rpgpe_test(job_flags_test SOURCES job_flags_test.cc LIBS rpgpe_cli_lib TIMEOUT 60)
rpgpe_test(cli_local_test SOURCES cli_local_test.cc LIBS rpgpe_cli_lib TIMEOUT 60)
add_dependencies(cli_local_test rpgpe)

# --- numerical core: RNG, search distribution, estimators, step rules ---
rpgpe_test(random_test SOURCES random_test.cc LIBS rpgpe_common)
rpgpe_test(random_simd_test SOURCES random_simd_test.cc LIBS rpgpe_common)
rpgpe_test(search_distribution_test SOURCES search_distribution_test.cc LIBS rpgpe_common)
rpgpe_test(estimator_test SOURCES estimator_test.cc LIBS rpgpe_common)
# The streaming engine against the materialized estimator it replaced.
rpgpe_test(estimator_streaming_test SOURCES estimator_streaming_test.cc support/reference_estimator.cc
           LIBS rpgpe_common)
rpgpe_test(optimizer_test SOURCES optimizer_test.cc LIBS rpgpe_common)
# Issue 17: SyS-PGPE, centered ranks, ClipUp and their spec / wire / checkpoint plumbing.
rpgpe_test(field_estimators_test SOURCES field_estimators_test.cc LIBS rpgpe_convert)

# --- coordinator: worker registry, dispatcher, faulty workers ---
rpgpe_test(worker_registry_test SOURCES worker_registry_test.cc LIBS rpgpe_coordinator_lib TIMEOUT 60)
rpgpe_test(dispatcher_test SOURCES dispatcher_test.cc LIBS rpgpe_coordinator_lib TIMEOUT 120)
rpgpe_test(job_manager_test SOURCES job_manager_test.cc LIBS rpgpe_coordinator_lib TIMEOUT 120)
rpgpe_test(environment_catalog_test SOURCES environment_catalog_test.cc LIBS rpgpe_coordinator_lib)
# Seeded-mutation fuzzing of specs, every coordinator request and worker sessions (corpus:
# tests/fuzz_corpus/; RPGPE_FUZZ_SECONDS per target, default 6).
rpgpe_test(fuzz_test SOURCES fuzz_test.cc LIBS rpgpe_coordinator_lib rpgpe_worker_lib TIMEOUT 300)
rpgpe_test(limits_test SOURCES limits_test.cc LIBS rpgpe_coordinator_lib rpgpe_daemon TIMEOUT 60)

# --- experiments (client/experiment.h): statistics, and the pipeline end to end ---
rpgpe_e2e_test(experiment_test SOURCES experiment_test.cc LIBS rpgpe_cli_lib TIMEOUT 600)
add_dependencies(experiment_test cartpole)

# --- brush environment and stroke rendering ---
rpgpe_test(brush_render_test SOURCES brush_render_test.cc LIBS rpgpe_brush_render PNG::PNG)
rpgpe_test(brush_env_test SOURCES brush_env_test.cc LIBS rpgpe_common)

# --- metrics and logs: the exposition format, /metrics over HTTP, JSON log lines; then the
# daemons' /metrics scraped during a real job (docs/observability.md) ---
rpgpe_test(metrics_test SOURCES metrics_test.cc
           LIBS rpgpe_daemon rpgpe_metrics_http PkgConfig::HTTPLIB nlohmann_json::nlohmann_json
           TIMEOUT 60)
rpgpe_e2e_test(metrics_e2e_test SOURCES metrics_e2e_test.cc LIBS PkgConfig::HTTPLIB rpgpe_tensorboard
               TIMEOUT 300)
# TensorBoard event files: CRC-32C, the TFRecord mask, a golden file (tests/data/golden.tfevents).
rpgpe_test(tensorboard_test SOURCES tensorboard_test.cc LIBS rpgpe_tensorboard TIMEOUT 60)

# --- transport security: TLS, mTLS, tokens, listen policy, size limits ---
rpgpe_e2e_test(security_test SOURCES security_test.cc LIBS rpgpe_transport TIMEOUT 300)
rpgpe_test(mlp_test SOURCES mlp_test.cc LIBS rpgpe_common)
rpgpe_e2e_test(netns_test SOURCES netns_test.cc TIMEOUT 300)

# --- deployment files (deploy/): consistent with the binaries' flags, ports and libraries ---
# Runs the built binaries (--help, and briefly the daemons with each deployment's arguments);
# they are built by `all`, which add_test cannot depend on.
find_package(Python3 COMPONENTS Interpreter REQUIRED)
add_test(NAME deploy_test
         COMMAND ${Python3_EXECUTABLE} ${PROJECT_SOURCE_DIR}/tests/deploy_test.py
                 --source ${PROJECT_SOURCE_DIR} --bin ${PROJECT_BINARY_DIR}/bin)
set_tests_properties(deploy_test PROPERTIES TIMEOUT 120 LABELS deploy)
# deploy/slurm/rpgpe.sbatch run through a SLURM cluster the script starts on this machine
# (needs root, slurm-wlm and munge; without them it prints "SKIP: reason", which ctest reports
# as skipped). Regular build only: it runs the built binaries, not the sanitizers' concern.
if(NOT RPGPE_SANITIZE)
  add_test(NAME slurm_test COMMAND bash ${PROJECT_SOURCE_DIR}/deploy/slurm/slurm-test.sh
                                   ${PROJECT_BINARY_DIR})
  set_tests_properties(slurm_test PROPERTIES TIMEOUT 900 LABELS "deploy;slurm"
                       SKIP_REGULAR_EXPRESSION "^SKIP: ")
endif()
# The image built and run for real under podman (deploy/container-test.sh; skipped, exit 77,
# where podman or root is missing). Regular build only: it builds its own binaries inside the
# image, and the host CLI it drives is this build's. It compiles the image at nice 19, so the
# tests beside it keep the CPU they need; it starts first (COST) so that its waits on Debian's
# archive overlap the rest of the suite.
if(NOT RPGPE_SANITIZE)
  add_test(NAME container_test
           COMMAND ${PROJECT_SOURCE_DIR}/deploy/container-test.sh ${PROJECT_BINARY_DIR})
  set_tests_properties(container_test PROPERTIES TIMEOUT 2700 SKIP_RETURN_CODE 77 COST 1000
                       LABELS deploy)
endif()

# --- lock annotations (absl::Mutex, ABSL_GUARDED_BY) checked by clang's thread-safety analysis ---
# g++ ignores the annotations; clang checks every production file (regular build only: the
# analysis does not depend on the sanitizers).
if(NOT RPGPE_SANITIZE)
  add_test(NAME thread_safety_check
           COMMAND ${Python3_EXECUTABLE} ${PROJECT_SOURCE_DIR}/tests/thread_safety_check.py
                   --build ${PROJECT_BINARY_DIR} --source ${PROJECT_SOURCE_DIR})
  # Compiles every production file with clang on every core: two of ctest's slots.
  set_tests_properties(thread_safety_check PROPERTIES TIMEOUT 600 SKIP_RETURN_CODE 77 LABELS lint
                       PROCESSORS 2 COST 120)
endif()

# --- environment plugins (common/include/rpgpe/env_plugin.h): loading, the cart-pole example,
# the worker's plugin hosts. The test plugins are built beside examples/plugins/cartpole.so. ---
foreach(plugin crashing_plugin wrong_abi_plugin bad_descriptor_plugin not_a_plugin)
  add_library(${plugin} MODULE support/${plugin}.c)
  target_link_libraries(${plugin} PRIVATE rpgpe::plugin)
  set_target_properties(${plugin} PROPERTIES PREFIX "" C_STANDARD 11 C_EXTENSIONS OFF
                        LIBRARY_OUTPUT_DIRECTORY ${RPGPE_PLUGIN_OUTPUT_DIR})
endforeach()
rpgpe_e2e_test(plugin_test SOURCES plugin_test.cc LIBS rpgpe_common rpgpe_convert TIMEOUT 300)
add_dependencies(plugin_test cartpole crashing_plugin wrong_abi_plugin bad_descriptor_plugin
                 not_a_plugin)
# Through a coordinator: needs the coordinator to resolve jobs against the workers' catalog
# (issue 12; until then it rejects the plugins' environment names at submit). Its own binary.
rpgpe_e2e_test(plugin_e2e_test SOURCES plugin_e2e_test.cc LIBS rpgpe_common TIMEOUT 600)
add_dependencies(plugin_e2e_test cartpole crashing_plugin)
# The example plugin built outside the tree from what rpgpe installs (header, CMake config,
# pkg-config file) gives the same environment (fingerprint) as the in-tree build.
add_test(NAME plugin_standalone_build_test
         COMMAND sh ${PROJECT_SOURCE_DIR}/tests/plugin_standalone_build_test.sh
                 ${PROJECT_SOURCE_DIR} ${PROJECT_BINARY_DIR})
set_tests_properties(plugin_standalone_build_test PROPERTIES TIMEOUT 120)

# --- scheduling (tests/run.sh runs ctest -j 2 x cores): the longest entries start first (COST,
# in seconds as measured in docs/testing.md; later runs use ctest's own measurements), so that
# the end of the pass is not one long test alone. ---
set_tests_properties(reliability_keepalive_test PROPERTIES COST 65)
set_tests_properties(reliability_test PROPERTIES COST 30)
set_tests_properties(netns_test PROPERTIES COST 20)
set_tests_properties(experiment_test distributed_test fuzz_test PROPERTIES COST 15)
if(NOT RPGPE_SANITIZE)
  set_tests_properties(slurm_test PROPERTIES COST 30)
endif()
