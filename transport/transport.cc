#include "transport/transport.h"

#include <arpa/inet.h>
#include <grpcpp/security/credentials.h>
#include <grpcpp/security/server_credentials.h>
#include <grpcpp/support/client_interceptor.h>

#include <algorithm>
#include <cctype>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <utility>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"

namespace rpgpe {
namespace {

absl::StatusOr<std::string> ReadFile(const std::string& flag, const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::InvalidArgumentError(absl::StrCat(flag, ": cannot read '", path, "'"));
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

// Adds the bearer token to the initial metadata of every call.
class TokenInterceptor : public grpc::experimental::Interceptor {
 public:
  explicit TokenInterceptor(const std::string* header) : header_(header) {}
  void Intercept(grpc::experimental::InterceptorBatchMethods* methods) override {
    if (methods->QueryInterceptionHookPoint(
            grpc::experimental::InterceptionHookPoints::PRE_SEND_INITIAL_METADATA)) {
      methods->GetSendInitialMetadata()->insert({"authorization", *header_});
    }
    methods->Proceed();
  }

 private:
  const std::string* header_;
};

class TokenInterceptorFactory : public grpc::experimental::ClientInterceptorFactoryInterface {
 public:
  explicit TokenInterceptorFactory(const std::string& token) : header_("Bearer " + token) {}
  grpc::experimental::Interceptor* CreateClientInterceptor(
      grpc::experimental::ClientRpcInfo* /*info*/) override {
    return new TokenInterceptor(&header_);
  }

 private:
  const std::string header_;
};

}  // namespace

absl::Status ResolveTransport(TransportOptions* o, bool daemon) {
  if (!o->token_file.empty()) {
    absl::StatusOr<std::string> token = ReadFile("--auth-token-file", o->token_file);
    if (!token.ok()) return token.status();
    o->token = std::string(absl::StripAsciiWhitespace(*token));
    if (o->token.empty()) {
      return absl::InvalidArgumentError(
          absl::StrCat("--auth-token-file: '", o->token_file, "' holds an empty token"));
    }
  } else if (const char* env = std::getenv("RPGPE_AUTH_TOKEN"); env != nullptr && *env != '\0') {
    o->token = std::string(absl::StripAsciiWhitespace(env));
  }
  for (char c : o->token) {
    if (c < 0x21 || c > 0x7e) {
      return absl::InvalidArgumentError(
          "auth token: must be printable ASCII without spaces (it travels in a header)");
    }
  }
  if (o->tls_cert.empty() != o->tls_key.empty()) {
    return absl::InvalidArgumentError("--tls-cert and --tls-key: give both or neither");
  }
  if (daemon && o->mtls && (o->tls_ca.empty() || o->tls_cert.empty())) {
    return absl::InvalidArgumentError("--mtls: needs --tls-cert, --tls-key and --tls-ca");
  }
  struct File {
    const char* flag;
    const std::string* path;
    std::string* pem;
  };
  for (const File& f : {File{"--tls-cert", &o->tls_cert, &o->tls_cert_pem},
                        File{"--tls-key", &o->tls_key, &o->tls_key_pem},
                        File{"--tls-ca", &o->tls_ca, &o->tls_ca_pem}}) {
    f.pem->clear();
    if (f.path->empty()) continue;
    absl::StatusOr<std::string> text = ReadFile(f.flag, *f.path);
    if (!text.ok()) return text.status();
    if (!absl::StrContains(*text, "-----BEGIN ")) {
      return absl::InvalidArgumentError(absl::StrCat(f.flag, ": '", *f.path, "' is not PEM"));
    }
    *f.pem = *std::move(text);
  }
  return absl::OkStatus();
}

bool IsLoopbackHost(const std::string& host_port) {
  std::string host = host_port;
  if (!host.empty() && host[0] == '[') {
    host = host.substr(1, host.find(']') - 1);
  } else if (const size_t colon = host.rfind(':'); colon != std::string::npos) {
    host = host.substr(0, colon);
  }
  if (host == "localhost" || host == "::1") return true;
  // 127.0.0.0/8 as an address, not any name that starts with "127."
  // (127.example.com is not loopback).
  in_addr v4{};
  return inet_pton(AF_INET, host.c_str(), &v4) == 1 && (ntohl(v4.s_addr) >> 24) == 127;
}

absl::Status ValidateHostPort(absl::string_view flag, const std::string& address) {
  const size_t colon = address.rfind(':');
  const std::string host = colon == std::string::npos ? "" : address.substr(0, colon);
  const std::string port = colon == std::string::npos ? "" : address.substr(colon + 1);
  int port_number = 0;
  const bool port_ok = !port.empty() && port.size() <= 5 &&
                       std::all_of(port.begin(), port.end(), ::isdigit) &&
                       (port_number = std::stoi(port)) >= 1 && port_number <= 65535;
  if (address.empty() || host.empty() || !port_ok || address.size() > 512) {
    return absl::InvalidArgumentError(absl::StrCat(
        flag, ": must be HOST:PORT with a port in [1, 65535], got '", address.substr(0, 128), "'"));
  }
  return absl::OkStatus();
}

absl::Status CheckListenAddress(const std::string& listen, const TransportOptions& o) {
  return CheckListenAddress("--listen", listen, o);
}

absl::Status CheckListenAddress(absl::string_view flag, const std::string& listen,
                                const TransportOptions& o) {
  if (IsLoopbackHost(listen) || o.tls_server()) return absl::OkStatus();
  if (!o.token.empty()) {
    // A bearer token in plaintext can be read off the wire and replayed.
    return absl::FailedPreconditionError(absl::StrCat(
        flag, ": ", listen,
        " is not a loopback address: a bearer token needs TLS there (--tls-cert/--tls-key), "
        "since a plaintext token can be read off the wire"));
  }
  if (o.insecure) return absl::OkStatus();
  return absl::FailedPreconditionError(absl::StrCat(
      flag, ": ", listen,
      " is not a loopback address; protect it with --tls-cert/--tls-key (and a token: "
      "--auth-token-file or $RPGPE_AUTH_TOKEN), or pass --insecure to serve it unprotected"));
}

absl::Status CheckDialAddress(absl::string_view flag, const std::string& target,
                              const TransportOptions& o) {
  if (o.token.empty() || o.tls_client() || IsLoopbackHost(target)) return absl::OkStatus();
  return absl::FailedPreconditionError(absl::StrCat(
      flag, ": ", target,
      " is not a loopback address: a bearer token needs TLS there (--tls-ca), since a plaintext "
      "token can be read off the wire"));
}

std::shared_ptr<grpc::ServerCredentials> ServerCredentialsFor(const TransportOptions& o) {
  std::shared_ptr<grpc::ServerCredentials> credentials;
  if (o.tls_server()) {
    grpc::SslServerCredentialsOptions ssl(
        o.mtls ? GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY
               : GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE);
    ssl.pem_root_certs = o.tls_ca_pem;
    ssl.pem_key_cert_pairs.push_back({o.tls_key_pem, o.tls_cert_pem});
    credentials = grpc::SslServerCredentials(ssl);
  } else if (!o.token.empty()) {
    // gRPC's auth layer (which checks the token) needs secure credentials;
    // without TLS that is "local" credentials, which accept loopback peers
    // only (CheckListenAddress refuses a token without TLS beyond loopback).
    credentials = grpc::experimental::LocalServerCredentials(LOCAL_TCP);
  } else {
    credentials = grpc::InsecureServerCredentials();
  }
  if (!o.token.empty()) {
    credentials->SetAuthMetadataProcessor(std::make_shared<TokenAuthProcessor>(o.token));
  }
  return credentials;
}

std::shared_ptr<grpc::Channel> ChannelFor(const std::string& target, const TransportOptions& o,
                                          grpc::ChannelArguments args) {
  std::shared_ptr<grpc::ChannelCredentials> credentials;
  if (o.tls_client()) {
    grpc::SslCredentialsOptions ssl;
    ssl.pem_root_certs = o.tls_ca_pem;  // empty: the system's roots
    ssl.pem_cert_chain = o.tls_cert_pem;
    ssl.pem_private_key = o.tls_key_pem;
    credentials = grpc::SslCredentials(ssl);
    if (!o.tls_server_name.empty()) args.SetSslTargetNameOverride(o.tls_server_name);
  } else {
    credentials = grpc::InsecureChannelCredentials();
  }
  args.SetMaxReceiveMessageSize(o.max_message_bytes);
  args.SetMaxSendMessageSize(o.max_message_bytes);
  std::vector<std::unique_ptr<grpc::experimental::ClientInterceptorFactoryInterface>> interceptors;
  if (!o.token.empty()) interceptors.push_back(std::make_unique<TokenInterceptorFactory>(o.token));
  return grpc::experimental::CreateCustomChannelWithInterceptors(target, credentials, args,
                                                                 std::move(interceptors));
}

bool ConstantTimeEquals(const std::string& given, const std::string& expected) {
  // Every byte of `expected` is compared against `given` (cycled), and the
  // length difference is folded in, so neither a prefix match nor the
  // position of the first difference changes the time taken.
  unsigned char diff = given.size() == expected.size() ? 0 : 1;
  const size_t n = given.size();
  for (size_t i = 0; i < expected.size(); ++i) {
    const unsigned char g = n == 0 ? 0 : static_cast<unsigned char>(given[i % n]);
    diff |= static_cast<unsigned char>(g ^ static_cast<unsigned char>(expected[i]));
  }
  return diff == 0;
}

grpc::Status TokenAuthProcessor::Process(const InputMetadata& auth_metadata,
                                         grpc::AuthContext* /*context*/,
                                         OutputMetadata* consumed_auth_metadata,
                                         OutputMetadata* /*response_metadata*/) {
  auto it = auth_metadata.find("authorization");
  if (it == auth_metadata.end()) {
    return grpc::Status(grpc::StatusCode::UNAUTHENTICATED,
                        "missing bearer token (authorization metadata)");
  }
  const std::string value(it->second.data(), it->second.size());
  constexpr char kPrefix[] = "Bearer ";
  if (!absl::StartsWith(value, kPrefix) ||
      !ConstantTimeEquals(value.substr(sizeof(kPrefix) - 1), token_)) {
    return grpc::Status(grpc::StatusCode::UNAUTHENTICATED, "invalid bearer token");
  }
  consumed_auth_metadata->insert({"authorization", value});
  return grpc::Status::OK;
}

}  // namespace rpgpe
