// The job flags shared by every `rpgpe` command that takes a job (`local`,
// `submit`, ...) and, as a subset, by commands that take only a rollout
// problem (`evaluate`), turned into a v1::JobSpec.
//
// Contract: only the flags the user actually gave are set in the proto, so
// proto `optional` fields stay unset and ResolveJobSpec (common/job_spec.h)
// resolves their defaults (the environment's horizon and discount, ...).
// With --spec FILE the file (protobuf JSON mapping of v1::JobSpec) is the
// starting point and every flag given explicitly overrides the file's value.
//
// Numbers are parsed strictly here ("abc", "1.5" for an integer, "nan",
// "inf", "1e999" are InvalidArgument naming the flag, e.g. "--discount: must
// be a finite number, got 'nan'"); names (method, step, ...) and ranges are
// checked later by ResolveJobSpec / ValidateJobSpec, whose messages name
// the spec field (e.g. "discount: must be in (0, 1], got 1.5").
//
// Example:
//   CLI::App* sub = app.add_subcommand("local", "...");
//   auto flags = std::make_shared<JobFlags>(sub);   // must outlive parsing
//   sub->callback([flags] {
//     absl::StatusOr<v1::JobSpec> proto = flags->ToProto();
//     ...
//   });
#ifndef RPGPE_CLIENT_JOB_FLAGS_H_
#define RPGPE_CLIENT_JOB_FLAGS_H_

#include <CLI/CLI.hpp>
#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/job_spec.h"
#include "rpgpe/v1/rpgpe.pb.h"

namespace rpgpe {

// The largest --spec file read (a spec with an initial eta of 1e6 numbers
// fits).
inline constexpr size_t kMaxSpecFileBytes = size_t{64} << 20;

// The whole file at `path` if it has at most `max_bytes`; InvalidArgument
// naming `flag` when it cannot be opened or read, or is larger (or endless,
// like /dev/zero).
absl::StatusOr<std::string> ReadFlagFile(absl::string_view flag, const std::string& path,
                                         size_t max_bytes);

enum class JobFlagSet {
  // Every job flag: --spec, --name, --env, --env-param, --max-force,
  // --method, --samples, --horizon, --discount, --iterations, --seed,
  // --lambda0, --lambda-schedule, --lambda-min, --lambda-max,
  // --lambda-factor, --variance-gradient, --sampling, --step, --alpha,
  // --learning-rate, --tau-floor, --fitness-shaping, --momentum, --max-speed,
  // --tau-learning-rate, --tau-max-change, --test-episodes, --test-interval,
  // --eta-init, --initial-eta, --initial-tau, --features, --bias, --policy,
  // --hidden, --output-tanh-scale.
  kJob,
  // Only what defines a rollout problem: --env, --env-param, --max-force,
  // --horizon, --discount, --seed, --features, --bias, --policy, --hidden,
  // --output-tanh-scale.
  kProblem,
};

// The flags registered on one App or subcommand. Not copyable or movable:
// CLI11 holds pointers into it, so it must outlive the App's parse (keep it
// in a shared_ptr captured by the subcommand's callback).
class JobFlags {
 public:
  explicit JobFlags(CLI::App* app, JobFlagSet set = JobFlagSet::kJob);
  JobFlags(const JobFlags&) = delete;
  JobFlags& operator=(const JobFlags&) = delete;

  // After parsing: the spec file (when --spec was given, else an empty
  // spec) with every given flag applied on top. Overriding rules beyond
  // "the flag wins":
  //   --env-param and --max-force set single entries of env.params, the
  //     file's other entries stay; --max-force F is --env-param max_force=F
  //     and wins over an --env-param max_force=... on the same line; when
  //     --env names another environment than the file's, the file's
  //     env.params are dropped (they belong to the other environment).
  //   --initial-eta replaces the file's list; --eta-init clears the file's
  //     initial_eta (which would otherwise win over eta_init).
  //   --initial-tau X sets initial_tau and clears initial_tau_vector;
  //     --initial-tau v1,v2,... sets initial_tau_vector.
  //   --policy linear clears the file's policy.hidden and
  //     policy.output_tanh_scale (they exist only for mlp); --hidden
  //     replaces the file's list.
  // InvalidArgument naming the flag for an unparsable value or an
  // unreadable/invalid spec file.
  absl::StatusOr<v1::JobSpec> ToProto() const;
  // ToProto() resolved as the coordinator resolves a submitted job
  // (ResolveJobSpec, common/job_spec.h: every default explicit, validated;
  // InvalidArgument naming the field). What `local` and `evaluate` run.
  absl::StatusOr<JobSpec> Resolve() const;

  // Whether `flag` (e.g. "--env") is registered and was given.
  bool Given(absl::string_view flag) const;
  // The names of the given flags (e.g. {"--env", "--horizon"}), in name order.
  std::vector<std::string> GivenFlags() const;

 private:
  struct Flag {
    std::string value;                // single-valued flags
    std::vector<std::string> values;  // --env-param
    CLI::Option* option = nullptr;
  };

  void Add(CLI::App* app, const std::string& name, const std::string& type_name,
           const std::string& help);
  // The value of a given single-valued flag, nullopt when not given.
  std::optional<std::string> Value(absl::string_view flag) const;

  // ToProto's parts: each applies the given flags of one part of the spec
  // (in this order, so the first bad flag is the one reported) and returns
  // the first flag's InvalidArgument.
  //   --env, --env-param, --env-version, --wait-for-env, --max-force.
  absl::Status ApplyEnvFlags(v1::JobSpec* proto) const;
  //   --features, --bias, --policy, --hidden, --output-tanh-scale.
  absl::Status ApplyPolicyFlags(v1::PolicySpec* policy) const;
  //   --horizon, --discount, --seed.
  absl::Status ApplyProblemScalarFlags(v1::JobSpec* proto) const;
  //   --method, --variance-gradient, --sampling, --fitness-shaping,
  //   --samples, --iterations, --test-episodes, --test-interval,
  //   --rollout-budget-ms, --record-vectors.
  absl::Status ApplyTrainingFlags(v1::JobSpec* proto) const;
  //   --lambda-schedule and its bounds, --step and its parameters.
  absl::Status ApplyStepRuleFlags(v1::LambdaSchedule* lambda, v1::StepRule* step) const;
  //   --eta-init, --initial-eta, --initial-tau.
  absl::Status ApplyInitialDistributionFlags(v1::JobSpec* proto) const;
  // A strict parser of one flag's value (ParseFiniteDouble, ParseInt32, ...
  // below).
  template <typename T>
  using FlagParser = absl::StatusOr<T> (*)(absl::string_view flag, absl::string_view text);
  // When `flag` was given: its value parsed by `parse` and passed to
  // (message->*setter).
  template <typename T, typename Message, typename Setter>
  absl::Status ApplyParsed(absl::string_view flag, FlagParser<T> parse, Message* message,
                           Setter setter) const;

  JobFlagSet flag_set_;
  std::map<std::string, Flag> flags_;
  bool wait_for_env_ = false;  // --wait-for-env
};

// Strict parsers for flag values. Surrounding whitespace is ignored; the
// rest must be exactly one number. Errors are InvalidArgument starting with
// "<flag>: ", e.g. "--discount: must be a finite number, got 'nan'".
absl::StatusOr<double> ParseFiniteDouble(absl::string_view flag, absl::string_view text);
absl::StatusOr<int32_t> ParseInt32(absl::string_view flag, absl::string_view text);
absl::StatusOr<int64_t> ParseInt64(absl::string_view flag, absl::string_view text);
absl::StatusOr<uint64_t> ParseUint64(absl::string_view flag, absl::string_view text);
// "true"/"false" (also "1"/"0", "yes"/"no", "on"/"off").
absl::StatusOr<bool> ParseBool(absl::string_view flag, absl::string_view text);
// A non-empty comma-separated list of finite numbers, e.g. "1,-2.5,3e-2";
// a bad entry i is reported as "<flag>[i]: must be a finite number, got ...".
absl::StatusOr<std::vector<double>> ParseDoubleList(absl::string_view flag, absl::string_view text);
// A non-empty comma-separated list of int32, e.g. "64,64"; a bad entry i is
// reported as "<flag>[i]: must be an integer, got ...".
absl::StatusOr<std::vector<int32_t>> ParseInt32List(absl::string_view flag, absl::string_view text);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_JOB_FLAGS_H_
