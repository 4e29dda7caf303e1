# client: the `rpgpe` command line. Everything but main.cc is in
# rpgpe_cli_lib so tests can link it; the binary goes to build/bin/rpgpe.
# docs/brush/kanji.shapes as a C string (builtin_shapes.h).
set(RPGPE_KANJI_SHAPES ${PROJECT_SOURCE_DIR}/docs/brush/kanji.shapes)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${RPGPE_KANJI_SHAPES})
file(READ ${RPGPE_KANJI_SHAPES} RPGPE_KANJI_SHAPES_TEXT)
file(CONFIGURE OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/builtin_shapes.cc
     CONTENT "#include \"client/builtin_shapes.h\"\nnamespace rpgpe {\nconst char kKanjiShapes[] = R\"shapes(@RPGPE_KANJI_SHAPES_TEXT@)shapes\";\n}  // namespace rpgpe\n"
     @ONLY)

# TensorBoard event files (tensorboard.h): CRC-32C, TFRecord frames, Event protos by hand.
add_library(rpgpe_tensorboard tensorboard.cc)
target_include_directories(rpgpe_tensorboard PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_tensorboard PUBLIC rpgpe_common absl::status absl::statusor absl::strings)

add_library(rpgpe_cli_lib
  ${CMAKE_CURRENT_BINARY_DIR}/builtin_shapes.cc
  brush_painting.cc
  command.cc
  coordinator_client.cc
  evaluate_command.cc
  experiment.cc
  experiments/brush.cc
  experiments/curves.cc
  experiments/head_to_head.cc
  experiments/learning_curves.cc
  experiments/one_step.cc
  experiments/support.cc
  experiments/trajectories.cc
  experiment_command.cc
  job_commands.cc
  job_control.cc
  job_queries.cc
  job_service.cc
  remote_flags.cc
  job_runner.cc
  job_flags.cc
  local_command.cc
  output.cc
  plot.cc
  remote_commands.cc
  render_command.cc
  tensorboard_history.cc
)
target_include_directories(rpgpe_cli_lib PUBLIC ${PROJECT_SOURCE_DIR} ${CLI11_INCLUDE_DIR})
target_link_libraries(rpgpe_cli_lib PUBLIC
  rpgpe_tensorboard
  rpgpe_convert
  rpgpe_proto
  rpgpe_transport_flags
  rpgpe_common
  rpgpe_brush_render
  nlohmann_json::nlohmann_json
  absl::status absl::statusor absl::strings absl::str_format)
rpgpe_unity(rpgpe_cli_lib)

add_executable(rpgpe main.cc)
target_link_libraries(rpgpe PRIVATE rpgpe_cli_lib)
set_target_properties(rpgpe PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
