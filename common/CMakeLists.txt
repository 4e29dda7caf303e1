# The numerical core: estimators, search distribution, environments,
# policies, trainer. Plain C++, Eigen and abseil; no gRPC or protobuf.
add_library(rpgpe_common
  environment.cc
  environments/lq.cc
  environments/mountain_car.cc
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
