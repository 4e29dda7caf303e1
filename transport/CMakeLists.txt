# How every process talks to the coordinator: transport security (TLS, mTLS,
# bearer tokens, the listen policy; transport.h), the coordinator's address
# (coordinator_address.h) and the transport's command-line flags, shared by
# the daemons' mains and the CLI (transport_flags.h).

# TLS, mTLS and bearer tokens for every daemon and client (transport.h).
add_library(rpgpe_transport transport.cc coordinator_address.cc)
target_include_directories(rpgpe_transport PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rpgpe_transport PUBLIC PkgConfig::GRPCPP absl::status absl::statusor absl::strings)

# The transport's command-line flags (CLI11), for mains and the CLI.
add_library(rpgpe_transport_flags transport_flags.cc)
target_include_directories(rpgpe_transport_flags PUBLIC ${PROJECT_SOURCE_DIR} ${CLI11_INCLUDE_DIR})
target_link_libraries(rpgpe_transport_flags PUBLIC rpgpe_transport)
rpgpe_unity(rpgpe_transport)
