// Command-line flags for TransportOptions (transport/transport.h), for the daemons'
// mains and the CLI. Kept apart from transport.h so that CLI11 stays out of
// the libraries that only use a channel or credentials.
#ifndef RPGPE_TRANSPORT_TRANSPORT_FLAGS_H_
#define RPGPE_TRANSPORT_TRANSPORT_FLAGS_H_

#include <CLI/CLI.hpp>

#include "transport/transport.h"

namespace rpgpe {

// Adds --tls-cert, --tls-key, --tls-ca, --auth-token-file; for processes
// that dial the coordinator (`dials`: the worker, the CLI) --tls-server-name;
// for daemons --mtls and --insecure (daemons have their own --max-message-mb,
// daemon/daemon.h), for clients --max-message-mb; all bound to *options.
// ResolveTransport reads the files afterwards.
void AddTransportFlags(CLI::App* app, TransportOptions* options, bool daemon, bool dials);

}  // namespace rpgpe

#endif  // RPGPE_TRANSPORT_TRANSPORT_FLAGS_H_
