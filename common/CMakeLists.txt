# The numerical core: estimators, search distribution, environments,
# policies, trainer. Plain C++, Eigen and abseil; no gRPC or protobuf.
add_library(rpgpe_common
  brush/shape.cc
  environment.cc
  environments/brush.cc
  environments/lq.cc
  environments/mountain_car.cc
  environments/synthetic.cc
  estimator.cc
  job_spec.cc
  optimizer.cc
  policy.cc
  random.cc
  rollout.cc
  rollout_backend.cc
  search_distribution.cc
  signals.cc
  thread_pool.cc
  trainer.cc
)
target_include_directories(rpgpe_common PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_common PUBLIC
  Eigen3::Eigen
  absl::status absl::statusor absl::strings absl::str_format absl::synchronization
  Threads::Threads)

# Stroke rendering for the brush environment (PNG via libpng).
add_library(rpgpe_brush_render brush/render.cc)
target_include_directories(rpgpe_brush_render PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_brush_render PUBLIC absl::status absl::statusor absl::strings PRIVATE PNG::PNG)

# The estimator's and sampler's loops run over N x d entries: -O3 lets GCC
# vectorize them. Only element-wise work is vectorized (GCC keeps the order
# of floating-point reductions without -ffast-math), so results are
# bit-identical to -O2.
set_source_files_properties(estimator.cc search_distribution.cc random.cc
                            PROPERTIES COMPILE_OPTIONS "-O3")
