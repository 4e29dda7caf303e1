# client: the `rpgpe` command line. Everything but main.cc is in
# rpgpe_cli_lib so tests can link it; the binary goes to build/bin/rpgpe.
#   command.h             the subcommands' plumbing (registration, global flags, exit codes)
#   coordinator_client.h  JobService (service/job_service.h) over gRPC
#   job_flags.h, remote_flags.h   the flags a job spec and a coordinator call take
#   commands/             the subcommands, grouped as docs/cli.md lists them
#   output/               what commands print: text, JSON, CSV (output.h), TensorBoard files

# TensorBoard event files (output/tensorboard.h): CRC-32C, TFRecord frames, Event protos by hand.
add_library(rpgpe_tensorboard output/tensorboard.cc)
target_include_directories(rpgpe_tensorboard PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_tensorboard PUBLIC rpgpe_common absl::status absl::statusor absl::strings)

add_library(rpgpe_cli_lib
  command.cc
  commands/cluster_commands.cc
  commands/evaluate_command.cc
  commands/experiment_command.cc
  commands/export_command.cc
  commands/job_commands.cc
  commands/job_control.cc
  commands/job_queries.cc
  commands/local_command.cc
  commands/render_command.cc
  coordinator_client.cc
  job_flags.cc
  output/output.cc
  output/tensorboard_history.cc
  remote_flags.cc
)
target_include_directories(rpgpe_cli_lib PUBLIC ${PROJECT_SOURCE_DIR} ${CLI11_INCLUDE_DIR})
target_link_libraries(rpgpe_cli_lib PUBLIC
  rpgpe_experiments
  rpgpe_tensorboard
  rpgpe_convert
  rpgpe_proto
  rpgpe_transport_flags
  rpgpe_service
  rpgpe_common
  nlohmann_json::nlohmann_json
  absl::status absl::statusor absl::strings absl::str_format)
rpgpe_unity(rpgpe_cli_lib)

add_executable(rpgpe main.cc)
target_link_libraries(rpgpe PRIVATE rpgpe_cli_lib)
rpgpe_link_static_deps(rpgpe)
set_target_properties(rpgpe PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
