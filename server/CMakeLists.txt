# server: the coordinator. Domain classes (job manager, dispatcher, worker
# registry, job store) compute on domain types; coordinator_service.cc and
# worker_hub.cc / hub_session.cc (worker sessions) are the only gRPC glue;
# main.cc wires them up.

# Durable job store: the interface and its contract (job_store.h), the forwarding wrapper
# (job_store_wrapper.h) and the SQLite implementation (sqlite_job_store.cc; schema, invariants
# and migrations in sqlite_schema.h, rows in sqlite_job_rows.h, the statement helper in
# sqlite_statement.h).
add_library(rpgpe_job_store
  job_store.cc
  sqlite_job_rows.cc
  sqlite_job_store.cc
  sqlite_schema.cc
  sqlite_statement.cc
)
target_include_directories(rpgpe_job_store PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_job_store
  PUBLIC rpgpe_common absl::status absl::statusor
  PRIVATE rpgpe_convert SQLite::SQLite3 absl::cord absl::function_ref absl::strings
          absl::synchronization)
rpgpe_unity(rpgpe_job_store)

# The coordinator's domain layer and its gRPC edges.
add_library(rpgpe_coordinator_lib
  batch_evaluation.cc
  batch_verification.cc
  coordinator.cc
  coordinator_service.cc
  dispatcher.cc
  environment_catalog.cc
  history_pages.cc
  iteration_phases.cc
  hub_session.cc
  job_committer.cc
  job_executor.cc
  job_limits.cc
  job_manager.cc
  job_scheduler.cc
  live_job.cc
  rpc_timing.cc
  store_health.cc
  store_lock.cc
  worker_client.cc
  worker_hub.cc
  watch_hub.cc
  worker_registry.cc
  worker_slots.cc
)
target_include_directories(rpgpe_coordinator_lib PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_coordinator_lib PUBLIC rpgpe_convert rpgpe_job_store rpgpe_transport
                      rpgpe_metrics spdlog::spdlog)

add_executable(rpgpe-coordinator main.cc coordinator_flags.cc)
target_link_libraries(rpgpe-coordinator PRIVATE rpgpe_coordinator_lib rpgpe_daemon)
set_target_properties(rpgpe-coordinator PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
rpgpe_unity(rpgpe_coordinator_lib)
rpgpe_unity(rpgpe-coordinator)
