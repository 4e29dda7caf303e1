# server

# Durable job store (SQLite; schema and invariants in job_store.cc).
add_library(rpgpe_job_store job_store.cc)
target_include_directories(rpgpe_job_store PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_job_store
  PUBLIC rpgpe_proto absl::status absl::statusor
  PRIVATE SQLite::SQLite3 absl::strings absl::synchronization)

# The coordinator's domain layer: registry, dispatcher, job manager.
add_library(rpgpe_coordinator_lib
  coordinator_service.cc
  dispatcher.cc
  job_manager.cc
  worker_client.cc
  worker_registry.cc
)
target_include_directories(rpgpe_coordinator_lib PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_coordinator_lib PUBLIC rpgpe_convert rpgpe_job_store rpgpe_transport spdlog::spdlog)

add_executable(rpgpe-coordinator main.cc)
target_include_directories(rpgpe-coordinator PRIVATE ${CLI11_INCLUDE_DIR})
target_link_libraries(rpgpe-coordinator PRIVATE rpgpe_coordinator_lib ${GRPCPP_REFLECTION})
set_target_properties(rpgpe-coordinator PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
