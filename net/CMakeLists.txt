# The daemons' shared pieces, between the wire format (proto/) and the
# binaries: transport security (TLS, mTLS, bearer tokens), its flags, and
# daemon start-up (flags, logging, signals, servers).

# TLS, mTLS and bearer tokens for every daemon and client (transport.h).
add_library(rpgpe_transport transport.cc coordinator_address.cc)
target_include_directories(rpgpe_transport PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_transport PUBLIC PkgConfig::GRPCPP absl::status absl::statusor absl::strings)

# The transport's command-line flags (CLI11), for mains and the CLI.
add_library(rpgpe_transport_flags transport_flags.cc)
target_include_directories(rpgpe_transport_flags PUBLIC ${PROJECT_SOURCE_DIR} ${CLI11_INCLUDE_DIR})
target_link_libraries(rpgpe_transport_flags PUBLIC rpgpe_transport)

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
rpgpe_unity(rpgpe_transport)
rpgpe_unity(rpgpe_daemon)
