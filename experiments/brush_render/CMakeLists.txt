# Stroke rendering for the brush environment (PNG via libpng); used by the
# CLI's `render` and `experiment brush` only, so it lives beside them.
add_library(rpgpe_brush_render render.cc)
target_include_directories(rpgpe_brush_render PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_brush_render PUBLIC absl::status absl::statusor absl::strings PRIVATE PNG::PNG)
