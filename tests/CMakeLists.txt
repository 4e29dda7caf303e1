# Every test file is one ctest entry of the same name (ctest -N lists them), and runs exactly
# its own tests. The files compile into a few group binaries, in unity batches
# (cmake/build_speed.cmake): a test file is mostly GoogleTest's, gRPC's and Eigen's headers,
# which a batch parses and generates once for all its files (docs/testing.md). A group's
# files therefore share one translation unit per batch: a name one file defines at namespace
# scope must not be defined by another file of its group (shared helpers live in
# tests/support/).
find_package(Python3 COMPONENTS Interpreter REQUIRED)

set(RPGPE_TEST_FLAGS_DIR ${CMAKE_CURRENT_BINARY_DIR}/test_groups)

# rpgpe_test_group(GROUP FILES ENTRY... LIBS ... [SOURCES ...] [DEPENDS ...])
#   One binary GROUP from the test files the entries name, and one ctest entry per ENTRY.
#   ENTRY is NAME (the entry NAME runs the tests of NAME.cc) or NAME=FILE,+PATTERN / ,-PATTERN
#   (the tests of FILE.cc that match, or do not match, a gtest PATTERN). After the link,
#   tests/test_groups.py reads the binary's own test list and writes each entry's
#   --gtest_flagfile; it fails the build unless every test is run by exactly one entry.
#   Entries get TIMEOUT 300, the build and source directories in their environment, and
#   SKIP_REGULAR_EXPRESSION for GTEST_SKIP (a skip is not a pass: tests/run.sh refuses it as
#   root); set_tests_properties adds to that.
function(rpgpe_test_group group)
  cmake_parse_arguments(ARG "" "" "FILES;LIBS;SOURCES;DEPENDS" ${ARGN})
  set(sources ${ARG_SOURCES})
  set(entry_specs "")
  set(names "")
  foreach(entry ${ARG_FILES})
    if(entry MATCHES "^([a-z0-9_]+)=([a-z0-9_]+)(,.*)?$")
      set(name ${CMAKE_MATCH_1})
      set(file ${CMAKE_MATCH_2})
      set(patterns "${CMAKE_MATCH_3}")
    else()
      set(name ${entry})
      set(file ${entry})
      set(patterns "")
    endif()
    list(APPEND sources ${file}.cc)
    list(APPEND entry_specs "${name}=tests/${file}.cc${patterns}")
    list(APPEND names ${name})
  endforeach()
  list(REMOVE_DUPLICATES sources)
  add_executable(${group} ${sources})
  target_link_libraries(${group} PRIVATE ${ARG_LIBS} GTest::gtest GTest::gmock GTest::gtest_main)
  rpgpe_test_build(${group})
  rpgpe_unity(${group})
  if(ARG_DEPENDS)
    add_dependencies(${group} ${ARG_DEPENDS})
  endif()
  add_custom_command(TARGET ${group} POST_BUILD
    COMMAND ${Python3_EXECUTABLE} ${PROJECT_SOURCE_DIR}/tests/test_groups.py
            --binary $<TARGET_FILE:${group}> --out-dir ${RPGPE_TEST_FLAGS_DIR}
            --source ${PROJECT_SOURCE_DIR} ${entry_specs}
    VERBATIM)
  foreach(name ${names})
    add_test(NAME ${name} COMMAND ${group} --gtest_flagfile=${RPGPE_TEST_FLAGS_DIR}/${name}.flags)
    set_tests_properties(${name} PROPERTIES TIMEOUT 300
      ENVIRONMENT "RPGPE_BUILD_DIR=${PROJECT_BINARY_DIR};RPGPE_SOURCE_DIR=${PROJECT_SOURCE_DIR}"
      SKIP_REGULAR_EXPRESSION "\\[  SKIPPED \\]")
  endforeach()
endfunction()

# --- support for the end-to-end tests: the real binaries on loopback (tests/support starts
# them) ---
add_library(rpgpe_test_support support/history.cc support/process.cc support/rpc.cc support/session.cc)
target_include_directories(rpgpe_test_support PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_test_support PUBLIC rpgpe_proto nlohmann_json::nlohmann_json GTest::gtest)
rpgpe_test_build(rpgpe_test_support)
rpgpe_unity(rpgpe_test_support)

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

# The test plugins (support/*.c), built beside examples/plugins/cartpole.so.
foreach(plugin crashing_plugin looping_plugin evil_plugin wrong_abi_plugin bad_descriptor_plugin
               not_a_plugin bad_actions_plugin)
  add_library(${plugin} MODULE support/${plugin}.c)
  target_link_libraries(${plugin} PRIVATE rpgpe::plugin)
  set_target_properties(${plugin} PROPERTIES PREFIX "" C_STANDARD 11 C_EXTENSIONS OFF
                        LIBRARY_OUTPUT_DIRECTORY ${RPGPE_PLUGIN_OUTPUT_DIR})
endforeach()
# The cart-pole example built with the plugin ABI's version-1 header (support/abi_v1: the
# header as it was before version 2, kept as it was), as a plugin from before the revision is.
add_library(cartpole_abi_v1 MODULE ${PROJECT_SOURCE_DIR}/examples/plugins/cartpole/cartpole.c)
target_include_directories(cartpole_abi_v1 PRIVATE support/abi_v1)
target_link_libraries(cartpole_abi_v1 PRIVATE m)
target_compile_options(cartpole_abi_v1 PRIVATE -ffp-contract=off)
set_target_properties(cartpole_abi_v1 PROPERTIES PREFIX "" C_STANDARD 11 C_EXTENSIONS OFF
                      LIBRARY_OUTPUT_DIRECTORY ${RPGPE_PLUGIN_OUTPUT_DIR})

# --- the numerical core (common/): RNG, search distribution, estimators (the streaming engine
# against the materialized estimator it replaced: support/reference_estimator.cc), step rules,
# trainer, environments (lq, mountain car, brush), policies (linear, MLP), rollouts, statistics,
# the thread pool ---
rpgpe_test_group(core_tests
  FILES trainer_test environment_test statistics_test thread_pool_test lq_test mountain_car_test
        policy_test rollout_test random_test random_simd_test search_distribution_test
        estimator_test estimator_streaming_test optimizer_test brush_env_test mlp_test
        reward_range_test action_space_test observation_norm_test
  SOURCES support/reference_estimator.cc
  LIBS rpgpe_common)

# The fault-injecting job store (support/fault_injecting_job_store.h), on the forwarding
# wrapper of server/job_store_wrapper.h, for the store's and the job manager's tests.
add_library(rpgpe_job_store_testing support/fault_injecting_job_store.cc)
target_include_directories(rpgpe_job_store_testing PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_job_store_testing PUBLIC rpgpe_job_store absl::synchronization
                      absl::time)
rpgpe_test_build(rpgpe_job_store_testing)

# --- the wire format (every protobuf <-> domain mapping round-trips; issue 17's SyS-PGPE,
# centered ranks and ClipUp plumbing), the job store (the SQLite store's own tests, the
# conformance suite every JobStore runs: job_store_conformance.h, the fault-injecting store),
# TensorBoard event files (CRC-32C, the TFRecord mask, a golden file:
# tests/data/golden.tfevents), stroke rendering ---
rpgpe_test_group(store_and_wire_tests
  FILES convert_test field_estimators_test job_store_test job_store_conformance_test
        fault_injecting_job_store_test tensorboard_test brush_render_test policy_file_test
  LIBS rpgpe_job_store rpgpe_job_store_testing rpgpe_convert rpgpe_tensorboard
       rpgpe_brush_render SQLite::SQLite3 PNG::PNG absl::strings)

# --- the coordinator's parts: worker registry, dispatcher (fault-injecting fakes), a batch
# evaluation and a worker session on fakes, the job manager and its parts (live job,
# scheduler, committer, watch hub; the manager on a failing store), history paging,
# environment catalog, limits; metrics: the exposition format, /metrics over HTTP, JSON log
# lines; the worker's chunk threads ---
rpgpe_test_group(coordinator_tests
  FILES worker_registry_test dispatcher_test dispatch_ledger_test batch_evaluation_test
        batch_verification_test
        hub_session_test job_manager_test job_manager_store_test live_job_test
        job_scheduler_test job_committer_test job_executor_test watch_hub_test
        history_pages_test environment_catalog_test limits_test metrics_test chunk_threads_test
  LIBS rpgpe_coordinator_lib rpgpe_worker_lib rpgpe_job_store_testing rpgpe_daemon rpgpe_metrics_http
       PkgConfig::HTTPLIB nlohmann_json::nlohmann_json)
set_tests_properties(worker_registry_test dispatch_ledger_test batch_evaluation_test
                     batch_verification_test
                     hub_session_test history_pages_test limits_test metrics_test live_job_test
                     job_scheduler_test watch_hub_test job_committer_test PROPERTIES TIMEOUT 60)
set_tests_properties(dispatcher_test job_manager_test job_manager_store_test job_executor_test
                     PROPERTIES TIMEOUT 120)

# Seeded-mutation fuzzing of specs, every coordinator request and worker sessions (corpus:
# tests/fuzz_corpus/; RPGPE_FUZZ_SECONDS per target, default 6). A binary of its own: it
# silences protobuf's log process-wide.
rpgpe_test_group(fuzz_tests FILES fuzz_test LIBS rpgpe_coordinator_lib rpgpe_worker_lib)

# --- the command line (client/): job flags, `rpgpe local`, the coordinator commands on a fake
# JobService (service/job_service.h) ---
rpgpe_test_group(cli_tests FILES job_flags_test cli_local_test cli_commands_test
  LIBS rpgpe_cli_lib DEPENDS rpgpe)
set_tests_properties(job_flags_test cli_local_test cli_commands_test PROPERTIES TIMEOUT 60)

# --- end to end, on the real binaries: distributed runs equal to `rpgpe local`; the CLI's
# conventions (docs/cli.md); delete / resume / fork and job ids across coordinators; bad input;
# limits, one owner per store, bad workers, sizes, cancellation (docs/reliability.md; the
# idle-minute keepalive test is its own entry so that it overlaps with the others); the
# experiments (experiments/experiment.h) end to end; the daemons' /metrics during a real job
# (docs/observability.md); transport security (TLS, mTLS, tokens, listen policy, size limits);
# network namespaces; environment plugins (common/include/rpgpe/env_plugin.h: loading, the
# cart-pole example, the worker's plugin hosts and their output in its log; through a
# coordinator; against a plugin with a fault for every promise of the hosts); the worker's
# session against a hub of the test's own (chunks beside a long one, a session ended mid-chunk) ---
rpgpe_test_group(e2e_tests
  FILES distributed_test cli_conventions_test job_commands_test bad_input_test
        "reliability_test=reliability_test,-Keepalive.*"
        "reliability_keepalive_test=reliability_test,+Keepalive.*"
        experiment_test metrics_e2e_test security_test netns_test plugin_test plugin_e2e_test
        plugin_output_test plugin_faults_test untrusted_workers_test store_file_test
        plugin_abi_test obs_norm_e2e_test policy_export_e2e_test worker_session_test
  LIBS rpgpe_test_support rpgpe_cli_lib rpgpe_worker_lib rpgpe_transport rpgpe_tensorboard
       rpgpe_common rpgpe_convert PkgConfig::HTTPLIB nlohmann_json::nlohmann_json
  DEPENDS rpgpe rpgpe-coordinator rpgpe-worker rpgpe-faulty-worker cartpole crashing_plugin
          looping_plugin evil_plugin wrong_abi_plugin bad_descriptor_plugin not_a_plugin
          cartpole_discrete cartpole_abi_v1 bad_actions_plugin mountain_car_continuous)
set_tests_properties(distributed_test cli_conventions_test job_commands_test bad_input_test
                     reliability_test reliability_keepalive_test experiment_test
                     metrics_e2e_test security_test netns_test plugin_test plugin_e2e_test
                     plugin_faults_test untrusted_workers_test store_file_test obs_norm_e2e_test
                     policy_export_e2e_test worker_session_test PROPERTIES LABELS e2e)
# netns_test: about 270 s under the sanitizers (a minute of chaos plus ten jobs' iterations),
# too close to the default 300 s on a loaded machine.
set_tests_properties(distributed_test job_commands_test reliability_test experiment_test
                     plugin_e2e_test netns_test PROPERTIES TIMEOUT 600)

# --- deployment files (deploy/): consistent with the binaries' flags, ports and libraries ---
# Runs the built binaries (--help, and briefly the daemons with each deployment's arguments);
# they are built by `all`, which add_test cannot depend on.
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
                       PROCESSORS 2 COST 40)
endif()

# The example plugin built outside the tree from what rpgpe installs (header, CMake config,
# pkg-config file) gives the same environment (fingerprint) as the in-tree build.
add_test(NAME plugin_standalone_build_test
         COMMAND sh ${PROJECT_SOURCE_DIR}/tests/plugin_standalone_build_test.sh
                 ${PROJECT_SOURCE_DIR} ${PROJECT_BINARY_DIR})
set_tests_properties(plugin_standalone_build_test PROPERTIES TIMEOUT 120)

# --- scheduling (tests/run.sh runs ctest -j 2 x cores): the longest entries start first (COST:
# their seconds in each pass, as measured for docs/testing.md; later runs use ctest's own
# measurements), so that no pass ends with one long test running alone ---
if(RPGPE_SANITIZE)
  set_tests_properties(experiment_test PROPERTIES COST 225)
  set_tests_properties(distributed_test PROPERTIES COST 220)
  set_tests_properties(netns_test PROPERTIES COST 205)
  set_tests_properties(cli_conventions_test PROPERTIES COST 85)
  set_tests_properties(reliability_keepalive_test PROPERTIES COST 70)
  set_tests_properties(reliability_test PROPERTIES COST 57)
  set_tests_properties(cli_local_test deploy_test job_commands_test PROPERTIES COST 30)
else()
  set_tests_properties(netns_test PROPERTIES COST 70)
  set_tests_properties(reliability_keepalive_test PROPERTIES COST 65)
  set_tests_properties(experiment_test PROPERTIES COST 48)
  set_tests_properties(slurm_test PROPERTIES COST 45)
  set_tests_properties(reliability_test PROPERTIES COST 30)
  set_tests_properties(distributed_test fuzz_test PROPERTIES COST 15)
endif()
set_tests_properties(tensorboard_test plugin_output_test PROPERTIES TIMEOUT 60)
