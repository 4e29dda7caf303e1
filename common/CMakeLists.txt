# The numerical core: estimators, search distribution, environments,
# policies, trainer. Plain C++, Eigen and abseil; no gRPC or protobuf.
add_library(rpgpe_common
  action_space.cc
  brush/shape.cc
  env_plugin_loader.cc
  environment.cc
  environment_fingerprint.cc
  environments/brush.cc
  environments/builtin.cc
  environments/lq.cc
  environments/mountain_car.cc
  environments/synthetic.cc
  estimator.cc
  exported_policy.cc
  noise_source.cc
  observation_norm.cc
  job_spec.cc
  names.cc
  optimizer.cc
  policy.cc
  portable_math.cc
  random.cc
  random_simd.cc
  rollout.cc
  rollout_backend.cc
  search_distribution.cc
  statistics.cc
  text.cc
  thread_pool.cc
  trainer.cc
  version.cc
)
target_include_directories(rpgpe_common PUBLIC ${PROJECT_SOURCE_DIR})
# The plugin ABI (include/rpgpe/env_plugin.h), header only: what a plugin
# builds against.
add_library(rpgpe_plugin_header INTERFACE)
target_include_directories(rpgpe_plugin_header INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/include)
add_library(rpgpe::plugin ALIAS rpgpe_plugin_header)
set_property(SOURCE version.cc APPEND PROPERTY COMPILE_DEFINITIONS "RPGPE_VERSION=\"${PROJECT_VERSION}\"")
target_link_libraries(rpgpe_common PUBLIC
  Eigen3::Eigen
  absl::status absl::statusor absl::strings absl::str_format absl::synchronization
  Threads::Threads ${CMAKE_DL_LIBS})
# Only env_plugin_loader.cc includes the ABI header.
target_link_libraries(rpgpe_common PRIVATE rpgpe_plugin_header)

# The estimator's and sampler's loops run over N x d entries: -O3 lets GCC
# vectorize them. Only element-wise work is vectorized (GCC keeps the order
# of floating-point reductions without -ffast-math), so results are
# bit-identical to -O2.
set_source_files_properties(search_distribution.cc PROPERTIES COMPILE_OPTIONS "-O3")
# The estimator's chunk kernels are compiled per instruction set
# (common/estimator.cc); without contraction every variant rounds alike.
set_source_files_properties(estimator.cc PROPERTIES COMPILE_OPTIONS "-O3;-ffp-contract=off")
# The random streams must give the same bits on every platform and in the
# Python port: no fused multiply-adds there (common/portable_math.h).
set_source_files_properties(random.cc PROPERTIES COMPILE_OPTIONS "-O3;-ffp-contract=off")
# The vectorized FillNormals (random_simd_kernel.inc, compiled per ISA level):
# the same, and -fno-math-errno so sqrt (of positive inputs only) vectorizes.
set_source_files_properties(random_simd.cc PROPERTIES COMPILE_OPTIONS
                            "-O3;-ffp-contract=off;-fno-math-errno")
set_source_files_properties(portable_math.cc PROPERTIES COMPILE_OPTIONS "-ffp-contract=off")
# The rest compiles in unity batches (cmake/build_speed.cmake). The files above, whose bits the
# histories depend on most directly, stay translation units of their own, compiled exactly as
# they always were (CMake leaves files with their own options out of batches anyway).
rpgpe_unity(rpgpe_common)
set_source_files_properties(search_distribution.cc estimator.cc random.cc random_simd.cc
                            portable_math.cc PROPERTIES SKIP_UNITY_BUILD_INCLUSION ON)
if(RPGPE_SANITIZE)
  # tests/run.sh compiles the sanitizer pass at -O0 (the sanitizers check more, not less,
  # without optimization, and it compiles in about half the time); the numerical core at -O1,
  # since the end-to-end tests spend their time in its loops (Eigen at -O0 runs about ten
  # times slower than at -O1).
  target_compile_options(rpgpe_common PRIVATE -O1)
endif()
