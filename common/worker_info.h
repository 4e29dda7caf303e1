// What the coordinator reports of one rollout worker (`rpgpe workers`).
// The coordinator's registry keeps one per live worker; the wire format
// converts it in proto/convert.h and the CLI gets it back from its
// coordinator client.
#ifndef RPGPE_COMMON_WORKER_INFO_H_
#define RPGPE_COMMON_WORKER_INFO_H_

#include <cstdint>
#include <string>

namespace rpgpe {

struct WorkerInfo {
  std::string id;       // assigned by the coordinator, "w-XXXXXXXX-N"
  std::string address;  // where the coordinator reaches it
  int threads = 1;      // rollouts it runs in parallel
  std::string name;     // free-form (host name)
  int64_t last_heartbeat_unix_ms = 0;
  int64_t chunks_done = 0;    // chunks it answered correctly
  int64_t chunks_failed = 0;  // attempts that failed on it
  int64_t rollouts_done = 0;  // samples of the chunks it answered
};

}  // namespace rpgpe

#endif  // RPGPE_COMMON_WORKER_INFO_H_
