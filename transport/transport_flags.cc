#include "transport/transport_flags.h"

namespace rpgpe {

void AddTransportFlags(CLI::App* app, TransportOptions* o, bool daemon, bool dials) {
  app->add_option("--tls-cert", o->tls_cert,
                  daemon ? "PEM certificate chain served (and presented to peers under mTLS)"
                         : "PEM client certificate (for a coordinator that requires mTLS)")
      ->type_name("FILE");
  app->add_option("--tls-key", o->tls_key, "PEM private key of --tls-cert")->type_name("FILE");
  app->add_option("--tls-ca", o->tls_ca, "PEM CA certificate(s) that sign peers' certificates")
      ->type_name("FILE");
  if (dials) {
    app->add_option("--tls-server-name", o->tls_server_name,
                    "name expected in the coordinator's certificate (default: the host called)")
        ->type_name("NAME");
  }
  app->add_option("--auth-token-file", o->token_file,
                  "bearer token file (default: $RPGPE_AUTH_TOKEN; none: no token)")
      ->type_name("FILE");
  if (!daemon) {
    app->add_option_function<int>(
           "--max-message-mb", [o](int mb) { o->max_message_bytes = mb << 20; },
           "largest gRPC message accepted or sent (default 64; large policies' histories need "
           "more, on the coordinator too)")
        ->type_name("MB")
        ->check(CLI::Range(1, 2047));
  }
  if (daemon) {
    app->add_flag("--mtls", o->mtls, "require client certificates signed by --tls-ca");
    app->add_flag("--insecure", o->insecure,
                  "allow a non-loopback --listen without TLS or a token (not recommended)");
  }
}

}  // namespace rpgpe
