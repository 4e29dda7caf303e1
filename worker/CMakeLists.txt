# The stateless rollout worker: it dials the coordinator (worker_session.h)
# and evaluates chunks (chunk_evaluator.h); plugin code runs in plugin hosts
# (plugin_sandbox.h: the host process, its containment, its start-up and its output).
add_library(rpgpe_worker_lib chunk_evaluator.cc plugin_catalog.cc plugin_containment.cc
            plugin_host.cc plugin_launcher.cc plugin_output.cc plugin_protocol.cc
            plugin_sandbox.cc worker_session.cc chunk_threads.cc)
target_include_directories(rpgpe_worker_lib PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_worker_lib PUBLIC rpgpe_convert rpgpe_transport rpgpe_metrics spdlog::spdlog)

add_executable(rpgpe-worker main.cc worker_flags.cc)
target_link_libraries(rpgpe-worker PRIVATE rpgpe_worker_lib rpgpe_daemon)
set_target_properties(rpgpe-worker PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
rpgpe_unity(rpgpe_worker_lib)
rpgpe_unity(rpgpe-worker)
