// What the coordinator reports of one rollout worker (`rpgpe workers`).
// The coordinator's registry keeps one per live worker; the wire format
// converts it in proto/convert.h and the CLI gets it back from its
// coordinator client.
#ifndef RPGPE_SERVICE_WORKER_INFO_H_
#define RPGPE_SERVICE_WORKER_INFO_H_

#include <cstdint>
#include <string>
#include <vector>

#include "common/environment.h"

namespace rpgpe {

// What a worker says of itself when it opens its session.
struct WorkerHello {
  std::string name;  // free-form: host name and pid by default
  int threads = 1;   // rollouts it runs in parallel
  std::string version;
  // What it can run, each with its fingerprint (ValidateEnvironmentInfo
  // holds for every entry the coordinator accepts).
  std::vector<EnvironmentInfo> environments;
};

// One build of an environment as the live workers offer it: the workers
// that announced the same name, version and fingerprint, with descriptors of
// the same digest (server/environment_catalog.h).
struct EnvironmentOffer {
  EnvironmentInfo descriptor;
  std::vector<std::string> worker_ids;
  std::vector<std::string> worker_names;
  // The distinct identities of those workers, sorted, and how many of them
  // are in good standing (past their probation).
  std::vector<std::string> identities;
  int identities_in_good_standing = 0;
};

struct WorkerInfo {
  std::string id;       // assigned by the coordinator, "w-XXXXXXXX-N"
  std::string address;  // the peer address its session comes from
  int threads = 1;      // rollouts it runs in parallel
  std::string name;     // free-form (host name and pid)
  int64_t last_heartbeat_unix_ms = 0;
  int64_t chunks_done = 0;    // chunks it answered correctly
  int64_t chunks_failed = 0;  // attempts that failed on it
  int64_t rollouts_done = 0;  // samples of the chunks it answered
  std::string version;        // its rpgpe version
  // What quarantine and probation are keyed on: "cert:SUBJECT" of the
  // client certificate under mTLS (renaming cannot shed it), else
  // "name@host" (a reconnect under the same name cannot shed it; a renamed
  // worker is a new identity, on probation).
  std::string identity;
  bool quarantined = false;
  std::string quarantine_reason;
  int64_t quarantined_until_unix_ms = 0;
  int consecutive_failures = 0;  // of its identity, since its last answered chunk
  // What it offers, as "name@version" (the catalog, ListEnvironments, has
  // the descriptors).
  std::vector<std::string> environments;
  // Chunks of its identity still to be verified on another worker before it
  // gets unverified work (0: in good standing; worker_registry.h).
  int probation_remaining = 0;
};

// A quarantined identity: its workers get no chunks until `until_unix_ms`
// or a release (`rpgpe workers --release`).
struct QuarantineInfo {
  std::string identity;
  std::string reason;
  int64_t until_unix_ms = 0;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVICE_WORKER_INFO_H_
