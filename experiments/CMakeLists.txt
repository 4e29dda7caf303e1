# The paper's experiments (section 4) and the head-to-head against the
# field's estimators, run through a JobRunner (job_runner.h: in-process, or
# through a coordinator's JobService), with their figures (gnuplot, plot.h)
# and the brush's paintings (brush_painting.h over brush_render/, libpng).
# `rpgpe experiment` and `rpgpe render` (client/commands/) call into it.

# docs/brush/kanji.shapes as a C string (builtin_shapes.h).
set(RPGPE_KANJI_SHAPES ${PROJECT_SOURCE_DIR}/docs/brush/kanji.shapes)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${RPGPE_KANJI_SHAPES})
file(READ ${RPGPE_KANJI_SHAPES} RPGPE_KANJI_SHAPES_TEXT)
file(CONFIGURE OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/builtin_shapes.cc
     CONTENT "#include \"experiments/builtin_shapes.h\"\nnamespace rpgpe {\nconst char kKanjiShapes[] = R\"shapes(@RPGPE_KANJI_SHAPES_TEXT@)shapes\";\n}  // namespace rpgpe\n"
     @ONLY)

add_subdirectory(brush_render)

add_library(rpgpe_experiments
  ${CMAKE_CURRENT_BINARY_DIR}/builtin_shapes.cc
  brush.cc
  brush_painting.cc
  curves.cc
  experiment.cc
  head_to_head.cc
  job_runner.cc
  learning_curves.cc
  one_step.cc
  plot.cc
  support.cc
  trajectories.cc
)
target_include_directories(rpgpe_experiments PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_experiments PUBLIC
  rpgpe_service
  rpgpe_common
  rpgpe_brush_render
  absl::status absl::statusor absl::strings absl::str_format absl::synchronization)
rpgpe_unity(rpgpe_experiments)
