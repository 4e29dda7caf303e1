# What a long-running process (the coordinator, a worker) needs around its
# service: start-up (shared flags, logging, servers; daemon.h), signals
# (signals.h), the machine's limits (cgroup CPU and memory; machine.h), and
# Prometheus metrics with their /metrics listener (metrics.h, metrics_http.h).

# Prometheus metrics: counters, gauges, histograms, the text format (metrics.h;
# no HTTP, no gRPC), and the /metrics HTTP listener (metrics_http.h, cpp-httplib).
add_library(rpgpe_metrics metrics.cc)
target_include_directories(rpgpe_metrics PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_metrics PUBLIC absl::synchronization absl::strings)
add_library(rpgpe_metrics_http metrics_http.cc)
target_include_directories(rpgpe_metrics_http PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_metrics_http PUBLIC rpgpe_metrics rpgpe_transport
                      PRIVATE PkgConfig::HTTPLIB)

# Daemon start-up: shared flags, logging, signals, servers (daemon.h).
add_library(rpgpe_daemon daemon.cc machine.cc signals.cc)
target_include_directories(rpgpe_daemon PUBLIC ${PROJECT_SOURCE_DIR} ${CLI11_INCLUDE_DIR})
target_link_libraries(rpgpe_daemon PUBLIC rpgpe_transport_flags rpgpe_common rpgpe_metrics_http
                      spdlog::spdlog absl::synchronization ${GRPCPP_REFLECTION})
rpgpe_unity(rpgpe_daemon)
