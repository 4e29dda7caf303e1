# client: the `rpgpe` command line. Everything but main.cc is in
# rpgpe_cli_lib so tests can link it; the binary goes to build/bin/rpgpe.
add_library(rpgpe_cli_lib
  brush_painting.cc
  command.cc
  evaluate_command.cc
  experiment.cc
  experiment_command.cc
  job_runner.cc
  job_flags.cc
  local_command.cc
  output.cc
  plot.cc
  remote_commands.cc
  render_command.cc
)
target_include_directories(rpgpe_cli_lib PUBLIC ${PROJECT_SOURCE_DIR} ${CLI11_INCLUDE_DIR})
target_link_libraries(rpgpe_cli_lib PUBLIC
  rpgpe_convert
  rpgpe_proto
  rpgpe_transport
  rpgpe_common
  rpgpe_brush_render
  nlohmann_json::nlohmann_json
  absl::status absl::statusor absl::strings absl::str_format)
target_compile_definitions(rpgpe_cli_lib PRIVATE RPGPE_VERSION="${PROJECT_VERSION}"
                                             RPGPE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

add_executable(rpgpe main.cc)
target_link_libraries(rpgpe PRIVATE rpgpe_cli_lib)
set_target_properties(rpgpe PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
