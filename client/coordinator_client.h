// The CLI's one client of the coordinator: connects from the connection
// flags every command shares, puts a deadline on every call, converts the
// wire format to domain types (proto/convert.h) and maps errors to
// messages a user can act on.
//
// Errors:
//   * the coordinator cannot be reached (UNAVAILABLE, or DEADLINE_EXCEEDED
//     on a call) -> Unavailable "cannot reach coordinator at ADDRESS
//     (CODE: message)", or "cannot reach coordinator at ADDRESS: connection
//     refused (...)" when nothing listens there. Calls do not wait for a
//     coordinator that is not there: a refused connection fails the call at
//     once, not at its deadline;
//   * an error the coordinator returned keeps its code, with the message
//     "CODE: message" (e.g. "NOT_FOUND: job 'j-404' not found").
//
// Example:
//   ConnectionFlags flags(sub);            // --coordinator, --timeout, TLS, token
//   ...after parsing...
//   absl::StatusOr<std::unique_ptr<CoordinatorClient>> client = CoordinatorClient::Connect(flags);
//   absl::StatusOr<Job> job = (*client)->GetJob("j-1");
//
// Thread safety: a client may be used by several threads at once.
#ifndef RPGPE_CLIENT_COORDINATOR_CLIENT_H_
#define RPGPE_CLIENT_COORDINATOR_CLIENT_H_

#include <CLI/CLI.hpp>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/job.h"
#include "common/job_spec.h"
#include "common/trainer.h"
#include "common/worker_info.h"
#include "net/transport.h"

namespace rpgpe {

// Where and how to reach the coordinator.
struct ConnectionOptions {
  std::string address;          // HOST:PORT
  TransportOptions transport;   // TLS and token (resolved by Connect)
  double timeout_seconds = 10;  // deadline of each call (not of Watch)
};

// The connection flags of every command that talks to a coordinator:
// --coordinator HOST:PORT (default $RPGPE_COORDINATOR, else
// 127.0.0.1:50051), --timeout SECONDS and the transport flags; all global
// flags (client/command.h: also accepted before the subcommand).
class ConnectionFlags {
 public:
  // Registers the flags on `app` (the same flags, help and defaults for
  // every command: --timeout's default is ConnectionOptions's). Must outlive
  // the parse (CLI11 keeps pointers into it).
  explicit ConnectionFlags(CLI::App* app);
  ConnectionFlags(const ConnectionFlags&) = delete;
  ConnectionFlags& operator=(const ConnectionFlags&) = delete;

  const ConnectionOptions& options() const { return options_; }
  CLI::Option* coordinator_option() const { return coordinator_option_; }

 private:
  ConnectionOptions options_;
  CLI::Option* coordinator_option_ = nullptr;
};

class CoordinatorClient {
 public:
  // Resolves the transport (InvalidArgument naming the flag) and opens a
  // channel; connecting happens on the first call.
  static absl::StatusOr<std::unique_ptr<CoordinatorClient>> Connect(ConnectionOptions options);
  static absl::StatusOr<std::unique_ptr<CoordinatorClient>> Connect(const ConnectionFlags& flags) {
    return Connect(flags.options());
  }
  ~CoordinatorClient();

  const std::string& address() const { return options_.address; }

  // The new job's id.
  absl::StatusOr<std::string> Submit(const JobRequest& request);
  absl::StatusOr<Job> GetJob(const std::string& id);
  absl::StatusOr<std::vector<JobSummary>> ListJobs();
  absl::StatusOr<Job> Cancel(const std::string& id);
  // DeleteJob, ResumeJob, ForkJob (rpgpe.proto): a finished job removed; a
  // cancelled job continued (returned); a finished job's state continued as
  // a new job for `iterations` more iterations (the new job; `name` ""
  // keeps the parent's).
  absl::Status Delete(const std::string& id);
  absl::StatusOr<Job> Resume(const std::string& id);
  absl::StatusOr<Job> Fork(const std::string& id, int64_t iterations, const std::string& name);
  // FailedPrecondition until the job has succeeded.
  absl::StatusOr<TrainingResult> Result(const std::string& id);
  // The whole committed history, read page by page (StreamHistory).
  absl::StatusOr<std::vector<IterationRecord>> History(const std::string& id);
  // Reads the committed history page by page (GetHistory with page tokens)
  // and calls `on_record` with each record in order as its page arrives;
  // false from `on_record` stops (Cancelled). `fields`: IterationRecord
  // field names for the read mask (empty: every field; fields left out are
  // at their defaults in the records).
  absl::Status StreamHistory(const std::string& id, const std::vector<std::string>& fields,
                             const std::function<bool(const IterationRecord&)>& on_record);
  // The live workers and, when `quarantined` is given, the quarantined
  // identities (some may have no live worker).
  absl::StatusOr<std::vector<WorkerInfo>> Workers(
      std::vector<QuarantineInfo>* quarantined = nullptr);
  // The catalog of what live workers offer (ListEnvironments).
  absl::StatusOr<std::vector<EnvironmentOffer>> Environments();
  // Lifts the quarantine of an identity or of a worker id's identity; the
  // identities released (NotFound when none was quarantined).
  absl::StatusOr<std::vector<std::string>> ReleaseWorker(const std::string& identity_or_id);

  // Streams the job's events from iteration `from_iteration` on (with
  // `tail`, from the later of that and the last `tail` records), calling
  // `on_event` for each (false stops the stream: Cancelled). OK when the
  // stream ended because the job reached a final state. The stream has a
  // deadline of `max_seconds`; it does not wait for an unreachable
  // coordinator (Unavailable at once, so the caller can retry).
  absl::Status Watch(const std::string& id, int64_t from_iteration, std::optional<int64_t> tail,
                     double max_seconds, const std::function<bool(const JobEvent&)>& on_event);

 private:
  struct Stub;
  CoordinatorClient(ConnectionOptions options, std::unique_ptr<Stub> stub);

  const ConnectionOptions options_;
  std::unique_ptr<Stub> stub_;
};

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_COORDINATOR_CLIENT_H_
