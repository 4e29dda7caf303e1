// Transport security shared by the coordinator, the worker and the CLI:
// TLS (optionally mutual) from PEM files, bearer-token authentication, and
// the rule that a daemon does not listen beyond loopback unprotected.
//
// Server side: ServerCredentialsFor() builds TLS or insecure credentials and,
// when a token is configured, installs a TokenAuthProcessor: gRPC's auth
// layer then rejects every call without "authorization: Bearer <token>"
// with UNAUTHENTICATED before any handler runs (the health service too; use
// a separate --health-listen port for probes). Client side: ChannelFor()
// builds a channel with TLS credentials (trusting tls_ca, presenting
// tls_cert/tls_key) and an interceptor that adds the bearer token to every
// call, so call sites need not remember it.
#ifndef RPGPE_TRANSPORT_TRANSPORT_H_
#define RPGPE_TRANSPORT_TRANSPORT_H_

#include <grpcpp/grpcpp.h>
#include <grpcpp/security/auth_metadata_processor.h>

#include <memory>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace rpgpe {

struct TransportOptions {
  std::string tls_cert;         // PEM file: this process's certificate chain
  std::string tls_key;          // PEM file: its private key
  std::string tls_ca;           // PEM file: CA(s) that sign peers' certificates
  bool mtls = false;            // server: require client certificates signed by tls_ca
  std::string tls_server_name;  // client: expected name in the server's certificate
  std::string token;            // bearer token ("" = none); resolved from the flags below
  std::string token_file;       // --auth-token-file (read by Resolve)
  bool insecure = false;        // allow a non-loopback listener without TLS or token
  int max_message_bytes = 64 << 20;

  // Filled by ResolveTransport: the PEM contents of the files above (read
  // once at start-up; rotating certificates needs a restart).
  std::string tls_cert_pem, tls_key_pem, tls_ca_pem;

  bool tls_server() const { return !tls_cert_pem.empty(); }
  bool tls_client() const { return !tls_ca_pem.empty() || !tls_cert_pem.empty(); }
};

// Reads the token (--auth-token-file, else $RPGPE_AUTH_TOKEN; surrounding
// whitespace trimmed) and the PEM files, and checks the TLS flags belong
// together. InvalidArgument naming the flag otherwise.
absl::Status ResolveTransport(TransportOptions* options, bool daemon);

// OK when `listen` is a loopback address (127.0.0.0/8, ::1, localhost), or
// TLS protects it, or (without a token) options.insecure is set (the caller
// then logs a warning). A token without TLS is refused beyond loopback: it
// would travel in plaintext. FailedPrecondition naming --listen otherwise.
absl::Status CheckListenAddress(const std::string& listen, const TransportOptions& options);
// The same rule for the listener of another flag (--metrics-listen): the
// message names `flag`.
absl::Status CheckListenAddress(absl::string_view flag, const std::string& listen,
                                const TransportOptions& options);
// The client side of the same rule: a bearer token is not sent in
// plaintext beyond loopback. FailedPrecondition naming `flag` when
// `target` is not loopback, a token is set and TLS is not.
absl::Status CheckDialAddress(absl::string_view flag, const std::string& target,
                              const TransportOptions& options);

// "HOST:PORT" (or a bare host) names 127.0.0.0/8, ::1 or localhost.
bool IsLoopbackHost(const std::string& host_port);

// OK for "HOST:PORT" with a port in [1, 65535]; InvalidArgument naming
// `flag` otherwise (an empty address, no port, port 0 or 99999).
absl::Status ValidateHostPort(absl::string_view flag, const std::string& address);

// Server credentials for resolved options (TLS when a certificate is set;
// mTLS when mtls); with a token, the credentials reject calls without it.
std::shared_ptr<grpc::ServerCredentials> ServerCredentialsFor(const TransportOptions& options);

// A channel to `target` with resolved options' TLS, token and message size,
// plus `args`.
std::shared_ptr<grpc::Channel> ChannelFor(const std::string& target,
                                          const TransportOptions& options,
                                          grpc::ChannelArguments args = {});

// Constant-time equality of two byte strings (the time depends only on the
// length of `expected`).
bool ConstantTimeEquals(const std::string& given, const std::string& expected);

// Checks "authorization: Bearer <token>" on every call (gRPC's auth layer).
class TokenAuthProcessor : public grpc::AuthMetadataProcessor {
 public:
  explicit TokenAuthProcessor(std::string token) : token_(std::move(token)) {}
  bool IsBlocking() const override { return false; }
  grpc::Status Process(const InputMetadata& auth_metadata, grpc::AuthContext* context,
                       OutputMetadata* consumed_auth_metadata,
                       OutputMetadata* response_metadata) override;

 private:
  const std::string token_;
};

}  // namespace rpgpe

#endif  // RPGPE_TRANSPORT_TRANSPORT_H_
