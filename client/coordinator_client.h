// The CLI's one client of the coordinator, the JobService (service/job_service.h)
// over gRPC: connects from the connection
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
//     "CODE: message" (e.g. "NOT_FOUND: job 'j-404' not found"); that
//     includes its own UNAVAILABLE, told from an unreachable coordinator by
//     its message's prefix (proto/grpc_status.h: kServerUnavailablePrefix),
//     e.g. "UNAVAILABLE: the coordinator cannot serve this now: job store
//     ...: database or disk is full".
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
#include "service/job_service.h"
#include "transport/transport.h"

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

// The JobService over gRPC (rpgpe.v1.Coordinator); its errors as above.
class CoordinatorClient : public JobService {
 public:
  // Resolves the transport (InvalidArgument naming the flag) and opens a
  // channel; connecting happens on the first call.
  static absl::StatusOr<std::unique_ptr<CoordinatorClient>> Connect(ConnectionOptions options);
  static absl::StatusOr<std::unique_ptr<CoordinatorClient>> Connect(const ConnectionFlags& flags) {
    return Connect(flags.options());
  }
  ~CoordinatorClient() override;

  const std::string& address() const { return options_.address; }

  // JobService (service/job_service.h), each one call with the deadline of
  // ConnectionOptions (Watch: `max_seconds`); StreamHistory is GetHistory
  // with page tokens and a read mask of `fields`.
  absl::StatusOr<std::string> Submit(const JobRequest& request) override;
  absl::StatusOr<Job> GetJob(const std::string& id) override;
  absl::StatusOr<std::vector<JobSummary>> ListJobs() override;
  absl::StatusOr<Job> Cancel(const std::string& id) override;
  absl::Status Delete(const std::string& id) override;
  absl::StatusOr<Job> Resume(const std::string& id) override;
  absl::StatusOr<Job> Fork(const std::string& id, int64_t iterations,
                           const std::string& name) override;
  absl::StatusOr<TrainingResult> Result(const std::string& id) override;
  absl::Status StreamHistory(const std::string& id, const std::vector<std::string>& fields,
                             const std::function<bool(const IterationRecord&)>& on_record) override;
  // One page of one record from `iteration`.
  absl::StatusOr<IterationRecord> Record(const std::string& id, int64_t iteration) override;
  // The stream does not wait for an unreachable coordinator (Unavailable at
  // once, so the caller can retry).
  absl::Status Watch(const std::string& id, int64_t from_iteration, std::optional<int64_t> tail,
                     double max_seconds,
                     const std::function<bool(const JobEvent&)>& on_event) override;
  absl::StatusOr<std::vector<WorkerInfo>> Workers(
      std::vector<QuarantineInfo>* quarantined) override;
  absl::StatusOr<std::string> QuarantineWorker(const std::string& worker, const std::string& reason,
                                               int64_t duration_ms, bool evict) override;
  absl::StatusOr<std::vector<std::string>> ReleaseWorker(
      const std::string& identity_or_id) override;
  absl::StatusOr<std::vector<EnvironmentOffer>> Environments() override;

 private:
  struct Stub;
  CoordinatorClient(ConnectionOptions options, std::unique_ptr<Stub> stub);

  const ConnectionOptions options_;
  std::unique_ptr<Stub> stub_;
};

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_COORDINATOR_CLIENT_H_
