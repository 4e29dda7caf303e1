// How `rpgpe` prints training progress, results, jobs, workers and
// environments. Shared by `local` and the coordinator commands, so the same
// spec prints the same lines whichever way it ran. docs/cli-output.md is the
// user's page; docs/output-schema.json the JSON Schema of every command's
// `--output json` (tests/python/test_output_schema.py checks each command
// against it).
//
// Formats (OutputFormat):
//   text   human-readable lines, e.g. one line per iteration
//            iter   3  mean -12.345  lambda 1.0e-05  baseline -11.2  |d| 3.21
//          (plus "  test -10.123" on test iterations), then a summary.
//   json   one JSON dialect, written here with nlohmann::json (never
//          protobuf's JSON mapping):
//            - snake_case keys; every key present in every object;
//            - integers (int64 included) as JSON integers, doubles as the
//              shortest text that parses back to the same double (so lines
//              round-trip exactly); null where a number or object has no
//              value (e.g. test_return of an iteration without a test, an
//              infinite parameter bound); strings are never null ("" when
//              empty); d-sized vectors are [] where not recorded;
//            - job states lower-case as the text says (JobStateName);
//            - one-shot commands (submit, status, cancel, result, evaluate)
//              print one object; list, workers and envs one object
//              {"items": [...]}; streaming commands (local, history, watch)
//              print JSON lines, each tagged "type": "iteration", "state"
//              or "result".
//   csv    (history, list) RFC 4180: a header line, then one row per
//          iteration / job; fields holding ',', '"' or a line break are
//          quoted with '"' doubled; an absent value is an empty field.
//   trace  (`local --trace FILE`) one JSON object per iteration with the
//          samples themselves (TraceToJson), for offline analysis.
#ifndef RPGPE_CLIENT_OUTPUT_OUTPUT_H_
#define RPGPE_CLIENT_OUTPUT_OUTPUT_H_

#include <google/protobuf/message.h>

#include <Eigen/Core>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/search_distribution.h"
#include "common/trainer.h"
#include "service/job.h"
#include "service/worker_info.h"

namespace rpgpe {

// Each command lists the formats it accepts. kTensorBoard writes event
// files to a directory instead of printing (`history --tensorboard-dir`).
enum class OutputFormat { kText, kJson, kCsv, kTensorBoard };

// "text", "json", "csv", "tensorboard".
std::string OutputFormatName(OutputFormat format);

// The format named `text` when it is one of `accepted`; otherwise
// InvalidArgument naming `flag` and the accepted names, e.g.
//   "--output: must be one of text, json; got 'xml'".
absl::StatusOr<OutputFormat> ParseOutputFormat(absl::string_view flag, absl::string_view text,
                                               const std::vector<OutputFormat>& accepted = {
                                                   OutputFormat::kText, OutputFormat::kJson});

// "text (default) or json", "text (default), json or csv": the --output
// help of a command accepting `accepted`.
std::string OutputFormatHelp(const std::vector<OutputFormat>& accepted);

nlohmann::json VectorToJson(const Eigen::VectorXd& v);

// A finite double, or null (JSON has no infinities or NaN).
nlohmann::json FiniteOrNull(double value);

// Any protobuf message in this dialect: its fields by their proto names,
// every field present (an unset optional scalar or message is null),
// 64-bit integers as numbers, enums as their value names, maps as objects,
// rpgpe.v1.DoubleList as a plain array, non-finite doubles as null. Used for
// the job spec (`status`) and environment descriptors.
nlohmann::json MessageToJson(const google::protobuf::Message& message);

// The text line of one iteration (no trailing newline):
//   "iter %3d  mean %.3f  lambda %.1e  baseline %.1f  |d| %.3g[  test %.3f]".
std::string FormatIterationText(const IterationRecord& record);

// What the columns of FormatIterationText mean (for --help).
extern const char kIterationColumnsHelp[];

// The JSON object of one iteration: type "iteration", iteration,
// mean_return, lambda, baseline, direction_norm, grad_j_norm, v_hat,
// total_steps, test_return (null when the iteration has no test), eta, tau
// (the distribution sampled from), eta_next, tau_next (after the step; []
// where the job's record_vectors policy dropped them), for a job with
// obs_norm obs_mean and obs_std (the observation normalizer its rollouts
// used, state_dim each; absent otherwise) and, when include_timing,
// seconds. `seconds` is the only timing field: every other
// value is a pure function of the job spec, so two runs of the same spec
// (any threads, in-process or through the coordinator) give identical
// objects once `seconds` is left out. `rpgpe history ID --output json`
// prints these same objects.
nlohmann::json RecordToJson(const IterationRecord& record, bool include_timing);

// The scalars of a record (RecordToJson without type and the vectors).
nlohmann::json RecordScalarsToJson(const IterationRecord& record);

// The final object: type "result", iterations, test_return (null when not
// `measured`, i.e. 0 test episodes), eta, tau.
nlohmann::json ResultToJson(const TrainingResult& result, bool measured);
// A best test: iteration, test_return, and eta and tau when it has them
// (results do; Job.best does not).
nlohmann::json BestToJson(const BestIterate& best);

// The final text lines (no trailing newline), e.g.
//   "test return over 100 episodes: -12.3\neta = [...]\ntau = [...]".
// `test_episodes` is the number of episodes result.test_return averages
// (0: not measured).
std::string FormatResultText(const TrainingResult& result, int test_episodes);

// `rpgpe status`: id, name, state, iteration, iterations, lambda, eta, tau
// (the distribution the next iteration samples from; [] before the job
// started), latest (RecordScalarsToJson or null), result (ResultToJson or
// null), error, reason, created_unix_ms, updated_unix_ms, spec (the
// resolved rpgpe.v1.JobSpec, MessageToJson).
nlohmann::json JobToJson(const Job& job);

// A state change of `rpgpe watch`: type "state", id, state, iteration,
// iterations (null when the event carried no spec), error, reason.
nlohmann::json StateEventToJson(const JobEvent& event, std::optional<int64_t> iterations);

// One item of `rpgpe list`: id, name, state, iteration, iterations, env,
// method, mean_return and test_return (null when none), error.
nlohmann::json JobSummaryToJson(const JobSummary& summary);

// One item of `rpgpe workers`: id, name, address, threads, version,
// identity, last_heartbeat_unix_ms, chunks_done, chunks_failed,
// rollouts_done, quarantined, quarantine_reason, quarantined_until_unix_ms
// (null when not quarantined), consecutive_failures, environments.
nlohmann::json WorkerInfoToJson(const WorkerInfo& info);
// identity, reason, until_unix_ms.
nlohmann::json QuarantineInfoToJson(const QuarantineInfo& info);
// One item of `rpgpe envs`: environment (the descriptor, MessageToJson of
// rpgpe.v1.EnvironmentDescriptor), worker_ids, worker_names.
nlohmann::json EnvironmentOfferToJson(const EnvironmentOffer& offer);

// One CSV field (RFC 4180): quoted when it holds ',', '"', CR or LF, with
// '"' doubled.
std::string CsvField(absl::string_view text);
// A double for CSV: the shortest round-trip text (as in JSON), "" for none.
std::string CsvDouble(std::optional<double> value);

// `history --output csv`: the header and one row per record (no trailing
// newline). The scalars of RecordToJson, then dim (d) and the summary
// columns tau_min, tau_max, tau_mean of the distribution sampled from (the
// vectors themselves are left out: `--output json` has them); an empty
// test_return where the iteration has no test, empty tau_* where the
// record's vectors were not recorded.
std::string HistoryCsvHeader();
std::string RecordToCsv(const IterationRecord& record);

// `list --output csv`: the header and one row per job.
std::string JobSummaryCsvHeader();
std::string JobSummaryToCsv(const JobSummary& summary);

// The trace object of one iteration: iteration, eta, tau, lambda, baseline,
// thetas (N arrays of d: the samples, regenerated one at a time from
// record.before and the job's seed/N/sampling), returns (N), direction (2d,
// eta part first, before normalisation), eta_next, tau_next, mean_return,
// test_return (null when the iteration ran no test).
nlohmann::json TraceToJson(const IterationRecord& record, uint64_t seed, int samples,
                           Sampling sampling);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_OUTPUT_OUTPUT_H_
