# The job service's model, between the numerical core and everything that
# serves or calls it: what a job is (job.h: states, status, events), what a
# worker is (worker_info.h), and the JobService interface the CLI's commands
# are written against (job_service.h). No gRPC, no protobuf: the coordinator
# computes on these types, proto/convert.h maps them to the wire, and the
# CLI's CoordinatorClient implements JobService over gRPC.
add_library(rpgpe_service job.cc job_service.cc policy_export.cc)
target_include_directories(rpgpe_service PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_service PUBLIC rpgpe_common absl::status absl::statusor absl::strings)
